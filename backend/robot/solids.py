"""Solid pieces of the robot: primitive shapes, their inertia, and lumping them into links.

Every inertia is the homogeneous solid's, computed in float64 and written out at full
precision by the generators, so MuJoCo and pinocchio read identical numbers.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from enum import StrEnum

import numpy as np
import numpy.typing as npt

from backend.robot.errors import RobotModelError

Vec3 = tuple[float, float, float]
Rgba = tuple[float, float, float, float]

CFRP_RGBA: Rgba = (0.15, 0.15, 0.17, 1.0)
ACTUATOR_RGBA: Rgba = (0.70, 0.72, 0.75, 1.0)
ELECTRONICS_RGBA: Rgba = (0.20, 0.50, 0.25, 1.0)
BATTERY_RGBA: Rgba = (0.20, 0.30, 0.60, 1.0)


class Shape(StrEnum):
    """Primitive solid of a part; its inertia is the homogeneous solid's."""

    BOX = "box"
    CYLINDER = "cylinder"


class Axis(StrEnum):
    """A coordinate axis of a link frame (a cylinder's axis)."""

    X = "x"
    Y = "y"
    Z = "z"


def check_positive(what: str, value: float) -> None:
    """Refuse anything but a finite number above zero, naming the value."""
    if not (math.isfinite(value) and value > 0.0):
        raise RobotModelError(f"{what} must be a finite number > 0, got {value!r}")


@dataclass(frozen=True, slots=True)
class RigidInertia:
    """Mass, centre of mass and inertia about the centre of mass, in one link's axes."""

    mass_kg: float
    """Mass."""
    com_m: Vec3
    """Centre of mass in the link frame."""
    inertia_kgm2: tuple[float, float, float, float, float, float]
    """(ixx, iyy, izz, ixy, ixz, iyz) about the centre of mass, link axes (MJCF order)."""

    def matrix(self) -> npt.NDArray[np.float64]:
        """The 3x3 inertia tensor about the centre of mass."""
        ixx, iyy, izz, ixy, ixz, iyz = self.inertia_kgm2
        return np.array([[ixx, ixy, ixz], [ixy, iyy, iyz], [ixz, iyz, izz]])


def combine_inertias(items: tuple[RigidInertia, ...]) -> RigidInertia:
    """Lump rigidly attached bodies into one (parallel-axis theorem, float64 throughout)."""
    mass = math.fsum(i.mass_kg for i in items)
    check_positive("combined mass", mass)
    com = sum((i.mass_kg * np.asarray(i.com_m) for i in items), np.zeros(3)) / mass
    total = np.zeros((3, 3))
    for i in items:
        d = np.asarray(i.com_m) - com
        total += i.matrix() + i.mass_kg * (float(d @ d) * np.eye(3) - np.outer(d, d))
    return RigidInertia(
        mass_kg=mass,
        com_m=(float(com[0]), float(com[1]), float(com[2])),
        inertia_kgm2=(
            float(total[0, 0]),
            float(total[1, 1]),
            float(total[2, 2]),
            float(total[0, 1]),
            float(total[0, 2]),
            float(total[1, 2]),
        ),
    )


@dataclass(frozen=True, slots=True)
class Part:
    """One solid piece of a link: its mass, shape and where it sits in the link frame."""

    name: str
    """Unique name; also the geom's name in the MJCF."""
    mass_kg: float
    """Mass of the piece."""
    shape: Shape
    """Primitive solid used for both the inertia and the drawing."""
    dims_m: tuple[float, ...]
    """Box: full edge lengths (x, y, z). Cylinder: (radius, length)."""
    center_m: Vec3
    """Centre of the solid in the link frame."""
    axis: Axis = Axis.Z
    """Cylinder axis in the link frame (ignored for boxes)."""
    rgba: Rgba = CFRP_RGBA
    """Colour of the drawing."""

    def __post_init__(self) -> None:
        check_positive(f"part {self.name!r} mass_kg", self.mass_kg)
        wanted = 3 if self.shape is Shape.BOX else 2
        if len(self.dims_m) != wanted:
            raise RobotModelError(
                f"part {self.name!r}: a {self.shape} needs {wanted} dimensions, got {self.dims_m!r}"
            )
        for d in self.dims_m:
            check_positive(f"part {self.name!r} dimension", d)

    @property
    def inertia(self) -> RigidInertia:
        """The homogeneous solid's inertia, about its centre, in the link axes."""
        m = self.mass_kg
        if self.shape is Shape.BOX:
            a, b, c = self.dims_m
            ixx, iyy, izz = (m * (b * b + c * c), m * (a * a + c * c), m * (a * a + b * b))
            ixx, iyy, izz = ixx / 12.0, iyy / 12.0, izz / 12.0
        else:
            r, h = self.dims_m
            along = m * r * r / 2.0
            across = m * (3.0 * r * r + h * h) / 12.0
            ixx, iyy, izz = (along if ax is self.axis else across for ax in Axis)
        return RigidInertia(m, self.center_m, (ixx, iyy, izz, 0.0, 0.0, 0.0))
