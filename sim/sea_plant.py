"""The MuJoCo side of every HypoSEA plant: rotors coupled to links through the spring.

Each actuator is a pair of hinges in one MuJoCo model, the rotor (motor-shaft coordinates)
and the link it drives; per step its ``HypoSeaDrive`` gives the spring torque and advances
the motor current, and the forces go in through ``qfrc_applied`` before one ``mj_step``.
The bench and the JIMI plants differ only in the model and in which joints pair up.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import mujoco

from backend.hyposea import HypoSeaParams
from sim.actuator import ActuatorState, HypoSeaDrive
from sim.errors import ScenarioError

_mj_step = mujoco.mj_step


class SeaPlant:
    """Rotor/link hinge pairs of a MuJoCo model driven by HypoSEA electrics (``Plant``)."""

    def __init__(
        self,
        model: Any,
        params: HypoSeaParams,
        rotor_joints: Sequence[str],
        link_joints: Sequence[str],
    ) -> None:
        if len(rotor_joints) != len(link_joints):
            raise ScenarioError("every rotor joint needs its link joint")
        self._model = model
        self._data = mujoco.MjData(model)
        self._dt = float(model.opt.timestep)

        def joint(name: str) -> int:
            index = int(mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_JOINT, name))
            if index < 0:
                raise ScenarioError(f"the model has no joint {name!r}")
            return index

        rotors = [joint(n) for n in rotor_joints]
        links = [joint(n) for n in link_joints]
        # Plain int lists: indexing Python lists is what keeps the per-step loop cheap.
        self._rq = [int(model.jnt_qposadr[j]) for j in rotors]
        self._rv = [int(model.jnt_dofadr[j]) for j in rotors]
        self._lq = [int(model.jnt_qposadr[j]) for j in links]
        self._lv = [int(model.jnt_dofadr[j]) for j in links]
        self._drives = [HypoSeaDrive(params) for _ in rotors]
        self._set_voltage = [d.set_voltage for d in self._drives]
        self._k_t = [d.params.k_t_nm_per_a for d in self._drives]
        self._ratio = [d.params.gear_ratio for d in self._drives]
        self._forces = [0.0] * model.nv
        # Views made once: every ``mjData.qpos`` access builds a new numpy view (~0.2 us).
        self._qpos_view = self._data.qpos
        self._qvel_view = self._data.qvel
        self._qfrc_view = self._data.qfrc_applied
        self._qpos: list[float] = self._qpos_view.tolist()
        self._qvel: list[float] = self._qvel_view.tolist()
        self._couplings = tuple(
            zip(
                self._drives,
                self._rq,
                self._rv,
                self._lq,
                self._lv,
                self._k_t,
                self._ratio,
                strict=True,
            )
        )
        """Per actuator: drive, rotor qpos/dof, link qpos/dof, K_T, N (one unpack per step)."""
        self._advances = tuple(
            (d.advance, rv) for d, rv in zip(self._drives, self._rv, strict=True)
        )
        """Per actuator: the drive's current step and its rotor dof (after the mj_step)."""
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
        """Number of HypoSEAs."""
        return len(self._drives)

    @property
    def model(self) -> Any:
        """The MuJoCo model (read it, do not change it while running)."""
        return self._model

    @property
    def data(self) -> Any:
        """The MuJoCo data (read it, do not change it while running)."""
        return self._data

    def actuator(self, index: int) -> HypoSeaDrive:
        """The electrical state of actuator ``index`` (current, temperature, bus)."""
        return self._drives[index]

    def sense(self, index: int) -> ActuatorState:
        """The state of actuator ``index`` now."""
        drive, rq, rv, lq, lv, _, _ = self._couplings[index]
        qpos = self._qpos
        qvel = self._qvel
        return ActuatorState(
            qpos[rq], qvel[rv], qpos[lq], qvel[lv], drive.current_a, drive.temp_c, drive.v_bus_v
        )

    def drive(self, index: int, voltage_v: float | None) -> None:
        """Set actuator ``index``'s motor voltage for the next step; None opens the bridge."""
        self._set_voltage[index](voltage_v)

    def _sync(self) -> None:
        """Copy the state out of MuJoCo after anything moved it."""
        self._qpos = self._qpos_view.tolist()
        self._qvel = self._qvel_view.tolist()

    def step(self) -> None:
        """Spring and motor forces from the state now, one mj_step for every actuator, then
        the currents over the step at the rotor speeds it took.

        The order is what makes every sample pair quantities of one instant, as the formulas
        of ``backend.hyposea`` do: the motor torque acting at the sampled angles is
        ``K_T i`` of the sampled current, and the current advances over the step with the
        step's own rotor speed (``q_r`` after minus before, over dt), not the one before it.
        Torque from the end-of-step current and back-EMF from the previous step's speed had
        paired a frame's current with the previous frame's angles (0.4 % of P_s in the
        observer's Electrical balance, 0.6 % of P_m in the Rotor one) and run the rotor a
        step ahead of the physics (7 mrad off a 100 kHz run after a 3 V step; 0.5 mrad now).
        Either order is a symplectic pair: per step the electromechanical mode decays by
        exp(-R dt / 2 L), as in continuous time.
        """
        qpos = self._qpos
        qvel = self._qvel
        forces = self._forces
        for drive, rq, rv, lq, lv, k_t, ratio in self._couplings:
            tau_e = drive.spring_torque_nm(qpos[rq], qpos[lq], qvel[rv], qvel[lv])
            forces[rv] = k_t * drive.current_a - tau_e / ratio
            forces[lv] = tau_e
        self._qfrc_view[:] = forces
        _mj_step(self._model, self._data)
        self._qpos = self._qpos_view.tolist()
        self._qvel = qvel = self._qvel_view.tolist()
        dt = self._dt
        for advance, rv in self._advances:
            advance(qvel[rv], dt)
        self._steps += 1
