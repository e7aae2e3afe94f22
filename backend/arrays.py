"""The one maker of read-only float arrays for the values that flow (dynamics terms, leg
terms, trajectory samples, the tick's 2 x 2 results): values are immutable (DESIGN.md), so
an array is sealed the moment it is built, in one place.
"""

from __future__ import annotations

import numpy as np
import numpy.typing as npt

FloatArray = npt.NDArray[np.float64]


def frozen(a: npt.ArrayLike) -> FloatArray:
    """A float64 copy of ``a`` that cannot be written to (one numpy call and a flag)."""
    out = np.array(a, dtype=np.float64)
    out.flags.writeable = False
    return out
