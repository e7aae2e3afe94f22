"""2 x 2 matrices and 2-vectors as tuples of Python floats: the arithmetic of the tick.

The stand leg's task space and joint space are both two-dimensional. numpy pays about a
microsecond of call overhead per operation on such tiny arrays, more than the arithmetic;
the same products written out on floats cost a tenth of that. Laws convert their inputs
once (``m2``, ``v2``), compute here, and build one numpy array for what they return.
"""

from __future__ import annotations

import math

import numpy as np
import numpy.typing as npt

from backend.arrays import frozen
from backend.control.errors import ControlError

#: ((a, b), (c, d)): rows of a 2 x 2 matrix.
Mat2 = tuple[tuple[float, float], tuple[float, float]]
#: (x, y).
Vec2 = tuple[float, float]
FloatArray = npt.NDArray[np.float64]


def m2(a: FloatArray) -> Mat2:
    """A 2 x 2 numpy array as a Mat2 (ControlError for another shape)."""
    try:
        (p, r), (s, u) = a.tolist()
    except (TypeError, ValueError):
        raise ControlError(f"expected a 2 x 2 matrix, got shape {np.shape(a)}") from None
    return (p, r), (s, u)


def v2(a: FloatArray) -> Vec2:
    """A 2-vector numpy array as a Vec2 (ControlError for another shape)."""
    try:
        x, y = a.tolist()
    except (TypeError, ValueError):
        raise ControlError(
            f"expected 2 numbers (x, z or hip, knee), got shape {np.shape(a)}"
        ) from None
    return x, y


def as_vec2(value: npt.ArrayLike, what: str) -> Vec2:
    """Two numbers as a Vec2: a tuple of two floats as it is (the laws pass those every
    tick), anything else through numpy; ControlError naming ``what`` for another shape."""
    if isinstance(value, tuple) and len(value) == 2:
        x, y = value
        if type(x) is float and type(y) is float:
            return x, y
    a = np.asarray(value, dtype=np.float64)
    if a.shape != (2,):
        raise ControlError(f"{what} must be 2 numbers (x, z or hip, knee), got shape {a.shape}")
    x, y = a.tolist()
    return x, y


def mul(a: Mat2, b: Mat2) -> Mat2:
    """a b."""
    (p, r), (s, u) = a
    (e, f), (g, h) = b
    return (p * e + r * g, p * f + r * h), (s * e + u * g, s * f + u * h)


def mul_t(a: Mat2, b: Mat2) -> Mat2:
    """a b^T."""
    (p, r), (s, u) = a
    (e, f), (g, h) = b
    return (p * e + r * f, p * g + r * h), (s * e + u * f, s * g + u * h)


def apply(a: Mat2, x: Vec2) -> Vec2:
    """a x."""
    (p, r), (s, u) = a
    return p * x[0] + r * x[1], s * x[0] + u * x[1]


def apply_t(a: Mat2, x: Vec2) -> Vec2:
    """a^T x."""
    (p, r), (s, u) = a
    return p * x[0] + s * x[1], r * x[0] + u * x[1]


def transpose(a: Mat2) -> Mat2:
    """a^T."""
    (p, r), (s, u) = a
    return (p, s), (r, u)


def det(a: Mat2) -> float:
    """det a."""
    (p, r), (s, u) = a
    return p * u - r * s


def inverse(a: Mat2) -> Mat2:
    """a^-1; ControlError when a is singular (or not finite)."""
    (p, r), (s, u) = a
    d = p * u - r * s
    if d == 0.0 or not math.isfinite(d):
        raise ControlError(f"2 x 2 matrix {[list(a[0]), list(a[1])]} is singular")
    return (u / d, -r / d), (-s / d, p / d)


def array(*parts: Mat2 | Vec2) -> FloatArray:
    """The parts flattened into one read-only float64 array (callers reshape views of it)."""
    flat: list[float] = []
    for part in parts:
        if isinstance(part[0], tuple):
            flat.extend(part[0])
            flat.extend(part[1])
        else:
            flat.extend(part)
    return frozen(flat)


def vec_array(x: Vec2) -> FloatArray:
    """One read-only 2-vector."""
    return frozen(x)


def mat_array(a: Mat2) -> FloatArray:
    """One read-only 2 x 2 matrix."""
    return frozen(a)
