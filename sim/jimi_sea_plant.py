"""JIMI with its two HypoSEAs in MuJoCo: the plant the emulated Knee and Hip boards drive.

The model is the elastic variant of ``backend.robot.mjcf.robot_mjcf`` generated from the same
description as the rigid model (``jimi_description(reflect_rotor=False)``): each HypoSEA's rotor
is its own hinge in motor-shaft coordinates (armature J_r, damping b_r), ``knee_rotor`` on the
thigh and ``hip_rotor`` on the body, where the actuator housings are. Exactly as on the bench
(``sim.bench``), the spring between rotor and joint and the motor torque are forces written in
Python every step through ``sim.actuator.HypoSeaDrive`` (formulas from ``backend.hyposea``):

- ``qfrc_applied[link] = tau_e(q_r / N - q_l)`` on the hip or knee joint,
- ``qfrc_applied[rotor] = K_T i - tau_e / N`` on its rotor.

Actuator order (and board order): index 0 = Knee, index 1 = Hip. qpos is the rigid model's
coordinates (``base_x, base_z, base_pitch`` as the mount has them, then ``hip, knee``) followed
by ``knee_rotor, hip_rotor``.

Start pose (``home``): the rigid model's home posture (knee 1.4 rad, foot under the hip) with
each spring preloaded to the deflection that holds it statically, so that nothing moves at t = 0
whether the bridges are on (a position hold at the present rotor angle) or off (the springs
alone carry the load until the rotors, free behind an open bridge, let go):

- ``stand``: the foot just touches the force plate (at another clamp height the knee bends
  so that it still does), the springs carry the leg's own weight;
- ``boom``: the foot carries the whole robot, the boom keeps the body upright;
- ``jimi``: as boom, and the whole robot is first tilted about the foot so that its centre of
  mass is right above it. It is an inverted pendulum on a point foot: it stands for a second or
  two and then topples, unless a balance controller acts.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Final

import mujoco
import numpy as np
import numpy.typing as npt

from backend.hyposea import ModelError, spring_deflection, spring_energy
from backend.robot.description import jimi_description, standing_pose
from backend.robot.errors import RobotModelError
from backend.robot.mjcf import ROTOR_JOINTS, robot_mjcf, scene_mjcf
from backend.robot.scenario import (
    BASE_PITCH,
    BASE_X,
    BASE_Z,
    Mount,
    Scenario,
    stand_knee_rad,
)
from sim.errors import ScenarioError
from sim.params import TrueParams
from sim.sea_plant import SeaPlant

#: Board names in actuator order.
BOARD_NAMES: Final = ("Knee", "Hip")
#: Joint driven by each actuator, in actuator order (rotors: ``backend.robot.mjcf.ROTOR_JOINTS``).
LINK_JOINTS: Final = ("knee", "hip")
KNEE: Final = 0
HIP: Final = 1
_GRAVITY: Final = 9.81
#: On the stand the springs are preloaded to press the foot on the force plate with this
#: vertical force at home [N]: enough that the plate reads a steady contact (a foot that only
#: touches reads noise around zero), small next to the leg's 35 N weight and the 2.5 kN a
#: hopping stance can reach.
STAND_PRELOAD_N: Final = 10.0

FloatArray = npt.NDArray[np.float64]


@dataclass(frozen=True, slots=True)
class BodyPose:
    """Where the body is: the hip axis in the world x-z plane and the body's pitch."""

    x_m: float
    z_m: float
    pitch_rad: float
    """About +y; positive tilts the top of the body forward (+x)."""


@dataclass(frozen=True, slots=True)
class SeaEnergy:
    """Mechanical energy of the robot with its actuators."""

    potential_j: float
    """Gravitational, zero at z = 0."""
    kinetic_j: float
    """Links and rotors (the rotors' armature included)."""
    spring_j: float
    """Stored in both hypocycloid springs."""

    @property
    def total_j(self) -> float:
        """Potential + kinetic + spring."""
        return self.potential_j + self.kinetic_j + self.spring_j


def sea_scene_model(
    params: TrueParams, scenario: Scenario, physics_hz: float
) -> tuple[mujoco.MjModel, str]:
    """Compile the elastic scene (floor, light, the robot file served from memory).

    Returns the model and the robot MJCF text.
    """
    if not 400.0 <= physics_hz <= 20_000.0:
        # Below 400 Hz MuJoCo would clamp the foot's 5 ms contact time constant.
        raise ScenarioError(f"physics_hz must lie in [400, 20000], got {physics_hz}")
    desc = jimi_description(sea=params.hyposea, reflect_rotor=False)
    robot = robot_mjcf(desc, scenario, rotors=params.hyposea, timestep_s=1.0 / physics_hz)
    name = scenario.model_name(desc) + "_sea"
    scene = scene_mjcf(f"{name}.xml", name)
    return mujoco.MjModel.from_xml_string(scene, {f"{name}.xml": robot.encode()}), robot


class JimiSeaPlant(SeaPlant):
    """JIMI on a mount, two HypoSEAs (Knee, Hip); implements ``sim.actuator.Plant``."""

    def __init__(
        self,
        params: TrueParams | None = None,
        mount: Mount = Mount.FREE,
        physics_hz: float = 2000.0,
        *,
        stand_hip_height_m: float | None = None,
    ) -> None:
        self.params = params or TrueParams()
        self._desc = jimi_description(sea=self.params.hyposea, reflect_rotor=False)
        self._stand_knee = 0.0
        """STAND: the knee bend that puts the sole on the plate at the clamp height."""
        try:
            if mount is Mount.STAND and stand_hip_height_m is not None:
                # The foot must reach the force plate: refuse a clamp it cannot stand from.
                stand_knee_rad(self._desc, stand_hip_height_m)
            self.scenario = Scenario(mount, stand_hip_height_m)
            if mount is Mount.STAND:
                self._stand_knee = stand_knee_rad(
                    self._desc, self.scenario.clamp_height_m(self._desc)
                )
            model, self.xml = sea_scene_model(self.params, self.scenario, physics_hz)
        except (RobotModelError, ValueError) as err:
            raise ScenarioError(f"cannot build the JIMI {mount.value} plant: {err}") from err
        super().__init__(model, self.params.hyposea, ROTOR_JOINTS, LINK_JOINTS)
        m = self._model

        def joint(name: str) -> int:
            return int(mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_JOINT, name))

        self._base = {n: int(m.jnt_qposadr[joint(n)]) for n in self.scenario.base_joints}
        self._body = int(mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_BODY, "body"))
        self._foot_geom = int(mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_GEOM, "foot"))
        self._foot_site = int(mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_SITE, "foot"))
        touch = int(mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_SENSOR, "foot_touch"))
        self._touch = int(m.sensor_adr[touch])
        # The force plate's 3-axis force sensor (stand only): its z is the measured GRF.
        plate = int(mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_SENSOR, "plate_force"))
        self._plate_z = int(m.sensor_adr[plate]) + 2 if plate >= 0 else -1
        self._mass = float(m.body_subtreemass[self._body])
        self._contact = np.zeros(6)
        self.home()

    # ------------------------------------------------------------------------ extras
    # Actuator 0 is the Knee, 1 the Hip (ROTOR_JOINTS / LINK_JOINTS order). After writing
    # the MuJoCo data's qpos/qvel from outside, call ``refresh``.
    def refresh(self) -> None:
        """Recompute after qpos/qvel were written from outside (mj_forward, cached state)."""
        mujoco.mj_forward(self._model, self._data)
        self._sync()

    def holding_torques(self) -> tuple[float, float]:
        """(knee, hip) joint torques that hold the present posture at rest [Nm].

        The foot pushes down with a vertical force at its centre: on the stand the preload
        ``STAND_PRELOAD_N`` on the force plate (the clamp carries the body); on the boom and
        free, the whole robot's weight M g.
        """
        m, d = self._model, self._data
        saved = d.qvel.copy()
        d.qvel[:] = 0.0
        mujoco.mj_forward(m, d)
        tau = np.array(d.qfrc_bias)
        push = STAND_PRELOAD_N if self.scenario.mount is Mount.STAND else self._mass * _GRAVITY
        jac = np.zeros((3, m.nv))
        mujoco.mj_jacSite(m, d, jac, None, self._foot_site)
        tau -= jac[2] * push
        d.qvel[:] = saved
        mujoco.mj_forward(m, d)
        return float(tau[self._lv[KNEE]]), float(tau[self._lv[HIP]])

    def home(self, *, preload: bool = True, lift_m: float = 0.0) -> None:
        """Back to the home posture at rest, currents zero, springs preloaded to hold it.

        ``lift_m`` raises the floating base (jimi, boom) that far above the ground (a drop
        test); ``preload=False`` leaves the springs at zero deflection.
        """
        m, d = self._model, self._data
        mujoco.mj_resetDataKeyframe(
            m, d, int(mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_KEY, "home"))
        )
        if self.scenario.mount is Mount.FREE:
            self._balance_over_foot()
        elif self.scenario.mount is Mount.STAND:
            self._reach_the_plate()
        if lift_m:
            if BASE_Z not in self._base:
                raise ScenarioError("lift_m needs a floating base (jimi or boom)")
            d.qpos[self._base[BASE_Z]] += lift_m
        for drive in self._drives:
            drive.set_voltage(None)
            drive.current_a = 0.0
            drive.temp_c = drive.params.ambient_c
            drive.v_bus_v = drive.params.supply_v
        torques = self.holding_torques() if preload else (0.0, 0.0)
        p = self.params.hyposea
        for k, tau in enumerate(torques):
            try:
                q_e = spring_deflection(tau, p.spring_k_n_per_m, p.spring_r_m, p.pretension_m)
            except ModelError as err:
                raise ScenarioError(f"{BOARD_NAMES[k]} cannot hold the home pose: {err}") from err
            d.qpos[self._rq[k]] = p.gear_ratio * (d.qpos[self._lq[k]] + q_e)
        self.refresh()

    def set_deflection(self, index: int, q_e_rad: float) -> None:
        """Turn rotor ``index`` so that its spring deflects by ``q_e_rad`` (links stay put)."""
        q_l = self._data.qpos[self._lq[index]]
        self._data.qpos[self._rq[index]] = self._ratio[index] * (q_l + q_e_rad)
        self.refresh()

    def _reach_the_plate(self) -> None:
        # At another clamp height the keyframe's knee would float above the plate or sink
        # into it: bend the knee so that the sole just touches it, foot under the hip.
        pose = standing_pose(self._desc, self._stand_knee)
        d = self._data
        d.qpos[self._lq[KNEE]] = pose.knee_rad
        d.qpos[self._lq[HIP]] = pose.hip_rad

    def _balance_over_foot(self) -> None:
        # Tilt the whole robot rigidly about the foot centre until the centre of mass is
        # straight above it: a rotation a about +y maps (x, z) to (x c + z s, -x s + z c).
        m, d = self._model, self._data
        mujoco.mj_forward(m, d)
        foot = d.site_xpos[self._foot_site]
        com = d.subtree_com[self._body]
        dx, dz = float(com[0] - foot[0]), float(com[2] - foot[2])
        a = math.atan2(-dx, dz)
        hx = float(d.qpos[self._base[BASE_X]] - foot[0])
        hz = float(d.qpos[self._base[BASE_Z]] - foot[2])
        c, s = math.cos(a), math.sin(a)
        d.qpos[self._base[BASE_X]] = float(foot[0]) + hx * c + hz * s
        d.qpos[self._base[BASE_Z]] = float(foot[2]) - hx * s + hz * c
        d.qpos[self._base[BASE_PITCH]] += a
        mujoco.mj_forward(m, d)

    def body_pose(self) -> BodyPose:
        """Hip axis position and body pitch (fixed by the stand or the boom where clamped)."""
        q = self._qpos
        base = self._base
        if BASE_X in base:
            x, z = q[base[BASE_X]], q[base[BASE_Z]]
        else:
            x, z = 0.0, float(self._data.xpos[self._body][2])
        return BodyPose(x, z, q[base[BASE_PITCH]] if BASE_PITCH in base else 0.0)

    def joint_angles(self) -> tuple[float, float]:
        """(knee, hip) link angles [rad]."""
        return self._qpos[self._lq[KNEE]], self._qpos[self._lq[HIP]]

    def deflections(self) -> tuple[float, float]:
        """(knee, hip) spring deflections q_r / N - q_l [rad]."""
        q, rq, lq, n = self._qpos, self._rq, self._lq, self._ratio
        return q[rq[KNEE]] / n[KNEE] - q[lq[KNEE]], q[rq[HIP]] / n[HIP] - q[lq[HIP]]

    def foot_normal_force(self) -> float:
        """Normal force on the foot from the ``foot_touch`` sensor [N] (cheap: per step)."""
        return float(self._data.sensordata[self._touch])

    def ground_reaction_n(self) -> float:
        """Vertical ground reaction force as the ground measures it [N] (cheap: per step).

        On the stand, the force plate's own force sensor (z, up); elsewhere, the foot's touch
        sensor on the floor.
        """
        at = self._plate_z if self._plate_z >= 0 else self._touch
        return float(self._data.sensordata[at])

    def foot_contact_force_world(self) -> FloatArray:
        """Sum of the contact forces the world exerts on the foot, world (x, y, z) [N]."""
        total = np.zeros(3)
        d = self._data
        foot = self._foot_geom
        for i in range(d.ncon):
            contact = d.contact[i]
            g1, g2 = int(contact.geom1), int(contact.geom2)
            if foot not in (g1, g2):
                continue
            mujoco.mj_contactForce(self._model, d, i, self._contact)
            # Rows of the contact frame are (normal, tangent, tangent) in world; the normal
            # points from geom1 to geom2 and the force acts on geom2 along it.
            world = contact.frame.reshape(3, 3).T @ self._contact[:3]
            total += world if g2 == foot else -world
        return total

    def energy(self) -> SeaEnergy:
        """Potential, kinetic (links and rotors) and spring energy now."""
        m, d = self._model, self._data
        mujoco.mj_energyPos(m, d)
        mujoco.mj_energyVel(m, d)
        p = self.params.hyposea
        spring = math.fsum(
            spring_energy(q_e, p.spring_k_n_per_m, p.spring_r_m, p.pretension_m)
            for q_e in self.deflections()
        )
        return SeaEnergy(float(d.energy[0]), float(d.energy[1]), spring)

    def warnings(self) -> dict[str, int]:
        """MuJoCo's warning counters that are not zero, by name."""
        return {
            mujoco.mjtWarning(i).name: int(w.number)
            for i, w in enumerate(self._data.warning)
            if w.number
        }
