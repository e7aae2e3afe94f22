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

import mujoco
import numpy as np

from sim.errors import ScenarioError
from sim.params import TrueParams
from sim.sea_plant import SeaPlant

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


class BenchPlant(SeaPlant):
    """``count`` HypoSEA benches in one MuJoCo model; implements ``sim.actuator.Plant``."""

    def __init__(self, params: TrueParams, count: int = 1, physics_hz: float = 2000.0) -> None:
        self.params = params
        self.xml = bench_xml(params, count, physics_hz)
        """The generated MJCF."""
        benches = range(1, count + 1)
        super().__init__(
            mujoco.MjModel.from_xml_string(self.xml),
            params.hyposea,
            [f"rotor{k}" for k in benches],
            [f"link{k}" for k in benches],
        )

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

    def place(self, index: int, q_r_rad: float, q_l_rad: float) -> None:
        """Put bench ``index`` at rest at the given angles (for tests and scenarios)."""
        d = self._data
        d.qpos[self._rq[index]] = q_r_rad
        d.qpos[self._lq[index]] = q_l_rad
        d.qvel[self._rv[index]] = 0.0
        d.qvel[self._lv[index]] = 0.0
        mujoco.mj_forward(self._model, d)
        self._sync()

    def warnings(self) -> int:
        """Number of MuJoCo warnings raised so far (instability, bad contacts...)."""
        return int(sum(self._data.warning.number))
