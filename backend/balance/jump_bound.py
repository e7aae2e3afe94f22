"""How high the squat jump can go within the HypoSEA-v2 limits, from the model alone.

The vertical jump keeps the body upright and the foot under the centre of mass, so the leg
has one degree of freedom left: the knee angle ``k`` fixes the hip angle and the height
``z(k)`` of the centre of mass above the foot. Along that path, neglecting the leg's own
inertia (which only lowers the height):

- the joint torques that hold a vertical ground force F are ``tau = -J_j^T (0, F)``, so the
  torque limit caps the force at ``F_max(k) = tau_max / max_j |J_j,z|``;
- the joints turn at ``v_z / z'(k)`` (knee) and ``v_z h'(k) / z'(k)`` (hip, ``h(k)`` the hip
  angle), so the speed limit caps the centre of mass's rise at
  ``v_max(k) = w_max |z'(k)| / max(1, |h'(k)|)``.

Marching up from the squat, ``v^2`` grows by ``2 (F_max / m - g) dz`` and is clipped at
``v_max^2``; taking off at ``k`` gives an apex ``z(k) + v^2 / 2 g``. The bound is the best
take-off over the path and over squat depths (the march from the deepest squat dominates
every shallower one). With the robot's kinematics ``z'(k)`` shrinks fast as the leg
straightens, so the speed limit, not the torque, sets the bound.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from backend.arrays import frozen
from backend.balance.errors import BalanceError
from backend.balance.rules import GRAVITY
from backend.hyposea import JOINT_SPEED_LIMIT_RAD_S
from backend.robot.description import HOME_KNEE_RAD, standing_pose
from backend.robot.dynamics import FloatArray, JimiDynamics

#: The seed's robot's squat jump [m].
SEED_JUMP_M = 0.36
#: The path's knee samples: from a deep squat to nearly straight [rad].
_DEEPEST_KNEE_RAD = 2.55
_STRAIGHTEST_KNEE_RAD = 0.15
_SAMPLES = 480


@dataclass(frozen=True, slots=True)
class UprightPath:
    """The leg's one-degree-of-freedom path: body upright, foot under the centre of mass.

    Arrays run from the deepest squat to the straightest leg (knee angle decreasing).
    """

    knee_rad: FloatArray
    """Knee angle k of each sample [rad]."""
    hip_rad: FloatArray
    """Hip angle h(k) that keeps the body upright with the centre of mass over the foot [rad]."""
    height_m: FloatArray
    """Centre of mass above the foot's centre."""
    dz_dknee_m: FloatArray
    """dz/dk (negative: the leg lengthens as the knee angle falls)."""
    dhip_dknee: FloatArray
    """dh/dk along the path."""
    force_max_n: FloatArray
    """Largest vertical ground force both joints hold within the torque limit [N]."""
    torque_limit_nm: float
    """Joint torque limit that ``force_max_n`` holds within [Nm]."""
    rise_per_joint_speed_m: FloatArray
    """|dz/dk| / max(1, |dh/dk|): the centre of mass's rise per rad/s of the faster joint
    [m/rad], so the speed limit caps the rise at ``w_max`` times this."""

    def speed_cap_mps(self, knee_rad: float, speed_limit_rad_s: float) -> float:
        """Fastest rise of the centre of mass at this knee angle with no joint faster than
        ``speed_limit_rad_s``."""
        # np.interp needs increasing abscissae: the path runs with the knee decreasing.
        per = np.interp(knee_rad, self.knee_rad[::-1], self.rise_per_joint_speed_m[::-1])
        return float(speed_limit_rad_s * per)


@dataclass(frozen=True, slots=True)
class JumpBound:
    """The highest squat jump the model allows within a torque and a speed limit."""

    height_m: float
    """Rise of the centre of mass from standing to the apex."""
    takeoff_knee_rad: float
    """Knee angle of the best take-off along the upright path."""
    takeoff_com_above_foot_m: float
    """Centre of mass above the foot at that take-off."""
    takeoff_speed_mps: float
    """Rise of the centre of mass at that take-off."""
    standing_com_above_foot_m: float
    """Centre of mass above the foot standing (before the crouch)."""
    torque_only_height_m: float
    """The same bound with the torque limit alone (no speed limit)."""
    knee_speed_for_seed_rad_s: float
    """The least knee speed at take-off for the seed's 0.36 m (the speed limit alone; the
    torque-limited push from the squat needs a little more to get there)."""
    torque_limit_nm: float
    """Joint torque limit the bound was computed within."""
    speed_limit_rad_s: float
    """Joint speed limit the bound was computed within."""

    def as_dict(self) -> dict[str, float]:
        """JSON-ready, the keys of ``jimi jump --json``'s ``bound``."""
        return {
            "height_m": self.height_m,
            "takeoff_knee_rad": self.takeoff_knee_rad,
            "takeoff_com_above_foot_m": self.takeoff_com_above_foot_m,
            "takeoff_speed_mps": self.takeoff_speed_mps,
            "standing_com_above_foot_m": self.standing_com_above_foot_m,
            "torque_only_height_m": self.torque_only_height_m,
            "knee_speed_for_seed_jump_rad_s": self.knee_speed_for_seed_rad_s,
            "seed_jump_m": SEED_JUMP_M,
            "torque_limit_nm": self.torque_limit_nm,
            "speed_limit_rad_s": self.speed_limit_rad_s,
        }


def _upright_q(dyn: JimiDynamics, data: Any, knee_rad: float) -> FloatArray:
    """q with the body upright and the hip angle that puts the centre of mass over the foot
    (Newton on the hip angle from the foot-under-the-hip pose)."""
    q = np.zeros(dyn.nv)
    q[-1] = knee_rad
    hip = standing_pose(dyn.description, knee_rad).hip_rad
    step = 1e-6

    def offset(h: float) -> float:
        q[-2] = h
        return float(dyn.world_p_com(data, q)[0] - dyn.world_p_foot(data, q)[0])

    for _ in range(30):
        dx = offset(hip)
        if abs(dx) < 1e-11:
            break
        hip -= dx * step / (offset(hip + step) - dx)
    q[-2] = hip
    return q


def description_torque_limit_nm(dyn: JimiDynamics) -> float:
    """The joint torque limit of the model's description: the bound holds one limit for both
    joints (each a HypoSEA-v2), the lower of the two."""
    d = dyn.description
    return min(d.hip.torque_limit_nm, d.knee.torque_limit_nm)


def upright_path(dyn: JimiDynamics, torque_limit_nm: float | None = None) -> UprightPath:
    """Sample the upright path of the model's leg (see the module's docstring); the torque
    limit is the description's unless given."""
    if torque_limit_nm is None:
        torque_limit_nm = description_torque_limit_nm(dyn)
    if not (math.isfinite(torque_limit_nm) and torque_limit_nm > 0.0):
        raise BalanceError(f"torque_limit_nm must be a finite number > 0, got {torque_limit_nm!r}")
    data = dyn.create_data()
    knees = np.linspace(_DEEPEST_KNEE_RAD, _STRAIGHTEST_KNEE_RAD, _SAMPLES)
    hips, heights, forces = [], [], []
    for k in knees:
        q = _upright_q(dyn, data, float(k))
        hips.append(float(q[-2]))
        heights.append(float(dyn.world_p_com(data, q)[2] - dyn.world_p_foot(data, q)[2]))
        jz = np.asarray(dyn.world_J_foot(data, q))[2, -2:]
        forces.append(torque_limit_nm / float(np.max(np.abs(jz))))
    z, h = np.array(heights), np.array(hips)
    dz, dh = np.gradient(z, knees), np.gradient(h, knees)
    return UprightPath(
        knee_rad=frozen(knees),
        hip_rad=frozen(h),
        height_m=frozen(z),
        dz_dknee_m=frozen(dz),
        dhip_dknee=frozen(dh),
        force_max_n=frozen(forces),
        torque_limit_nm=torque_limit_nm,
        rise_per_joint_speed_m=frozen(np.abs(dz) / np.maximum(1.0, np.abs(dh))),
    )


def _apex_m(height_m: float, rise_mps: float) -> float:
    """Centre of mass above the foot at the apex of a flight from this height and rise."""
    return height_m + rise_mps * rise_mps / (2.0 * GRAVITY)


def _march(path: UprightPath, mass_kg: float, speed_limit_rad_s: float) -> tuple[int, float]:
    """(index, v) of the best take-off marching up from the deepest squat."""
    cap = speed_limit_rad_s * path.rise_per_joint_speed_m
    v2, best, best_i, best_v = 0.0, -math.inf, 0, 0.0
    for i in range(1, len(path.knee_rad)):
        dz = float(path.height_m[i] - path.height_m[i - 1])
        push = float(path.force_max_n[i - 1]) / mass_kg - GRAVITY
        v2 = min(max(v2 + 2.0 * push * dz, 0.0), float(cap[i]) ** 2)
        v = math.sqrt(v2)
        apex = _apex_m(float(path.height_m[i]), v)
        if apex > best:
            best, best_i, best_v = apex, i, v
    return best_i, best_v


def jump_bound(
    dyn: JimiDynamics,
    torque_limit_nm: float | None = None,
    speed_limit_rad_s: float = JOINT_SPEED_LIMIT_RAD_S,
    standing_knee_rad: float = HOME_KNEE_RAD,
    path: UprightPath | None = None,
) -> JumpBound:
    """The squat jump's bound for this model within the limits (see the module's docstring).

    ``path`` is this model's ``upright_path`` if the caller has sampled it already (it takes
    a few hundred model evaluations); its torque limit must then be ``torque_limit_nm``.
    The limits are the description's torque and the HypoSEA-v2's speed unless given.
    """
    if not (math.isfinite(speed_limit_rad_s) and speed_limit_rad_s > 0.0):
        raise BalanceError(
            f"speed_limit_rad_s must be a finite number > 0, got {speed_limit_rad_s!r}"
        )
    if path is None:
        path = upright_path(dyn, torque_limit_nm)
    elif torque_limit_nm is not None and path.torque_limit_nm != torque_limit_nm:
        raise BalanceError(
            f"the path was sampled within {path.torque_limit_nm!r} Nm; a bound within "
            f"{torque_limit_nm!r} Nm needs a path sampled within that limit"
        )
    mass = dyn.total_mass_kg
    data = dyn.create_data()
    q = _upright_q(dyn, data, standing_knee_rad)
    standing = float(dyn.world_p_com(data, q)[2] - dyn.world_p_foot(data, q)[2])
    i, v = _march(path, mass, speed_limit_rad_s)
    i_free, v_free = _march(path, mass, math.inf)
    apex = _apex_m(float(path.height_m[i]), v)
    apex_free = _apex_m(float(path.height_m[i_free]), v_free)
    # Least knee speed for the seed's jump: v = sqrt(2 g (standing + 0.36 - z)) at a take-off
    # from z, the knee at v max(1, |h'|) / |z'| (its hip share included).
    rise = np.maximum(standing + SEED_JUMP_M - path.height_m, 0.0)
    need = np.sqrt(2.0 * GRAVITY * rise) / np.maximum(path.rise_per_joint_speed_m, 1e-9)
    return JumpBound(
        height_m=apex - standing,
        takeoff_knee_rad=float(path.knee_rad[i]),
        takeoff_com_above_foot_m=float(path.height_m[i]),
        takeoff_speed_mps=v,
        standing_com_above_foot_m=standing,
        torque_only_height_m=apex_free - standing,
        knee_speed_for_seed_rad_s=float(np.min(need)),
        torque_limit_nm=path.torque_limit_nm,
        speed_limit_rad_s=speed_limit_rad_s,
    )
