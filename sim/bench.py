"""The HypoSEA test bench in MuJoCo: one HypoSEA-v2 swinging a pendulum, N benches per model.

This is the energy-recovery experiment of seed 000: the actuator's link is a 0.3 m rod with
a 2 kg mass at its end on a horizontal hinge, q_l = 0 hanging straight down, with hard stops
at +-2.6 rad. Each bench has two hinge joints about the same horizontal axis:

- ``rotor<k>`` in motor-shaft coordinates (armature = rotor inertia, damping = rotor
  friction) on a massless body that touches nothing;
- ``link<k>`` carrying the rod and the mass (damping = link bearing friction, limited range).

The spring between them and the motor are forces written in Python every step from
``backend.hyposea`` (through ``sim.actuator.HypoSeaDrive``); MuJoCo integrates the rest.
Several benches share one model, so one ``mj_step`` advances all of them.
"""

from __future__ import annotations

from typing import Any

import mujoco
import numpy as np

from sim.actuator import ActuatorState, HypoSeaDrive
from sim.errors import ScenarioError
from sim.params import TrueParams

#: Spacing of the benches along x [m]; they never touch (no geom collides).
_SPACING_M = 1.0
_HINGE_HEIGHT_M = 1.0
_TIP_RADIUS_M = 0.04
_ROD_RADIUS_M = 0.01


def bench_xml(params: TrueParams, count: int, physics_hz: float) -> str:
    """The MJCF of ``count`` independent benches, generated from the true parameters."""
    if count < 1:
        raise ScenarioError(f"bench count must be at least 1, got {count}")
    if not 100.0 <= physics_hz <= 100_000.0:
        raise ScenarioError(f"physics_hz must lie in [100, 100000], got {physics_hz}")
    hs = params.hyposea
    b = params.bench
    dt = 1.0 / physics_hz
    # MuJoCo clamps solref to twice the timestep; keep the stop as stiff as that allows.
    stop_timeconst = max(0.005, 4.0 * dt)
    bodies = []
    for k in range(1, count + 1):
        x = (k - 1) * _SPACING_M
        bodies.append(
            f"""
    <body name="rotor{k}" pos="{x:.3f} -0.08 {_HINGE_HEIGHT_M}">
      <joint name="rotor{k}" type="hinge" axis="0 1 0" armature="{hs.j_rotor_kgm2!r}"
             damping="{hs.b_rotor_nms!r}" limited="false"/>
      <inertial pos="0 0 0" mass="1e-6" diaginertia="1e-10 1e-10 1e-10"/>
    </body>
    <body name="link{k}" pos="{x:.3f} 0 {_HINGE_HEIGHT_M}">
      <joint name="link{k}" type="hinge" axis="0 1 0" damping="{b.link_damping_nms!r}"
             limited="true" range="{-b.hard_stop_rad!r} {b.hard_stop_rad!r}"
             solreflimit="{stop_timeconst!r} 1"/>
      <geom name="rod{k}" type="capsule" fromto="0 0 0 0 0 {-b.rod_length_m!r}"
            size="{_ROD_RADIUS_M}" mass="{b.rod_mass_kg!r}"/>
      <geom name="tip{k}" type="sphere" pos="0 0 {-b.rod_length_m!r}"
            size="{_TIP_RADIUS_M}" mass="{b.tip_mass_kg!r}"/>
    </body>"""
        )
    return f"""<mujoco model="hyposea_bench">
  <compiler angle="radian"/>
  <option timestep="{dt!r}" gravity="0 0 -9.81" integrator="Euler"/>
  <default>
    <geom contype="0" conaffinity="0"/>
  </default>
  <worldbody>{"".join(bodies)}
  </worldbody>
</mujoco>
"""


class BenchPlant:
    """``count`` HypoSEA benches in one MuJoCo model; implements ``sim.actuator.Plant``."""

    def __init__(self, params: TrueParams, count: int = 1, physics_hz: float = 2000.0) -> None:
        self.params = params
        self.xml = bench_xml(params, count, physics_hz)
        """The generated MJCF."""
        self._model = mujoco.MjModel.from_xml_string(self.xml)
        self._data = mujoco.MjData(self._model)
        self._dt = float(self._model.opt.timestep)
        self._count = count
        m = self._model
        rotor = [
            mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_JOINT, f"rotor{k}")
            for k in range(1, count + 1)
        ]
        link = [
            mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_JOINT, f"link{k}") for k in range(1, count + 1)
        ]
        # Plain int lists: indexing Python lists is what keeps the per-step loop cheap.
        self._rq = [int(m.jnt_qposadr[j]) for j in rotor]
        self._lq = [int(m.jnt_qposadr[j]) for j in link]
        self._rv = [int(m.jnt_dofadr[j]) for j in rotor]
        self._lv = [int(m.jnt_dofadr[j]) for j in link]
        self._drives = [HypoSeaDrive(params.hyposea) for _ in range(count)]
        self._k_t = [d.params.k_t_nm_per_a for d in self._drives]
        self._ratio = [d.params.gear_ratio for d in self._drives]
        self._forces = [0.0] * m.nv
        self._qpos: list[float] = self._data.qpos.tolist()
        self._qvel: list[float] = self._data.qvel.tolist()
        self._steps = 0

    @property
    def dt(self) -> float:
        """The physics step [s]."""
        return self._dt

    @property
    def time_s(self) -> float:
        """Simulated time since the plant was built [s]."""
        return self._steps * self._dt

    @property
    def actuator_count(self) -> int:
        """Number of benches."""
        return self._count

    @property
    def model(self) -> Any:
        """The MuJoCo model (read it, do not change it while running)."""
        return self._model

    @property
    def data(self) -> Any:
        """The MuJoCo data (read it, do not change it while running)."""
        return self._data

    def link_inertia_kgm2(self, index: int) -> float:
        """The link's inertia about its hinge, as MuJoCo has it (rod, tip sphere and all):
        the exact value an observer needs to close the link power balance."""
        # Scratch data of our own: the running loop owns self.data (and the inertia of one
        # body about a fixed hinge does not depend on the pose).
        scratch = mujoco.MjData(self.model)
        mujoco.mj_forward(self.model, scratch)
        full = np.zeros((self.model.nv, self.model.nv))
        mujoco.mj_fullM(self.model, scratch, full)
        dof = self._lv[index]
        return float(full[dof, dof])

    def actuator(self, index: int) -> HypoSeaDrive:
        """The electrical state of bench ``index`` (current, temperature, bus)."""
        return self._drives[index]

    def sense(self, index: int) -> ActuatorState:
        """The state of bench ``index`` now."""
        d = self._drives[index]
        return ActuatorState(
            self._qpos[self._rq[index]],
            self._qvel[self._rv[index]],
            self._qpos[self._lq[index]],
            self._qvel[self._lv[index]],
            d.current_a,
            d.temp_c,
            d.v_bus_v,
        )

    def drive(self, index: int, voltage_v: float | None) -> None:
        """Set bench ``index``'s motor voltage for the next step; None opens the bridge."""
        self._drives[index].set_voltage(voltage_v)

    def place(self, index: int, q_r_rad: float, q_l_rad: float) -> None:
        """Put bench ``index`` at rest at the given angles (for tests and scenarios)."""
        d = self._data
        d.qpos[self._rq[index]] = q_r_rad
        d.qpos[self._lq[index]] = q_l_rad
        d.qvel[self._rv[index]] = 0.0
        d.qvel[self._lv[index]] = 0.0
        mujoco.mj_forward(self._model, d)
        self._qpos = d.qpos.tolist()
        self._qvel = d.qvel.tolist()

    def step(self) -> None:
        """Spring and motor forces from the state now, then one mj_step for every bench."""
        qpos = self._qpos
        qvel = self._qvel
        forces = self._forces
        dt = self._dt
        for k, drive in enumerate(self._drives):
            rv = self._rv[k]
            lv = self._lv[k]
            w_r = qvel[rv]
            tau_e = drive.spring_torque_nm(qpos[self._rq[k]], qpos[self._lq[k]], w_r, qvel[lv])
            i = drive.advance(w_r, dt)
            forces[rv] = self._k_t[k] * i - tau_e / self._ratio[k]
            forces[lv] = tau_e
        d = self._data
        d.qfrc_applied[:] = forces
        mujoco.mj_step(self._model, d)
        self._qpos = d.qpos.tolist()
        self._qvel = d.qvel.tolist()
        self._steps += 1

    def warnings(self) -> int:
        """Number of MuJoCo warnings raised so far (instability, bad contacts...)."""
        return int(sum(self._data.warning.number))
