"""Cost per control step of the pinocchio terms: ``python -m backend.robot.benchmark``.

Times ``JimiDynamics.terms`` (M, C v, g, CoM and centroidal momentum, copied into read-only
arrays) and, for comparison, the bare pinocchio calls, at random states of the free robot.
Prints the best of several repeats, in microseconds per step.
"""

from __future__ import annotations

import argparse
import time
import timeit
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt
import pinocchio as pin

from backend.robot.dynamics import JimiDynamics


@dataclass(frozen=True, slots=True)
class StepCost:
    """Best-of-repeats cost of one step, in microseconds."""

    terms_us: float
    """``JimiDynamics.terms``: the wrapped, validated, copied result."""
    bare_pinocchio_us: float
    """``crba``, ``nonLinearEffects``, ``computeGeneralizedGravity`` and
    ``computeCentroidalMomentum`` called directly, results left in ``data``."""
    compute_all_terms_us: float
    """The single ``computeAllTerms`` pass that ``terms`` uses, results left in ``data``."""


def _best_us(fn: Callable[[], object], number: int, repeat: int) -> float:
    return min(timeit.repeat(fn, number=number, repeat=repeat)) / number * 1e6


def _bare_step(
    dyn: JimiDynamics, seed: int
) -> tuple[Callable[[], None], Callable[[], object], Callable[[], object]]:
    """(bare four calls, ``terms``, ``computeAllTerms``) at one random state."""
    data = dyn.create_data()
    model = dyn.model
    rng = np.random.default_rng(seed)
    q = rng.uniform(-1.0, 1.0, dyn.nv)
    v = rng.uniform(-3.0, 3.0, dyn.nv)

    def bare() -> None:
        """The four queries without the wrapper's validation and copies."""
        pin.crba(model, data, q)
        pin.nonLinearEffects(model, data, q, v)
        pin.computeGeneralizedGravity(model, data, q)
        pin.computeCentroidalMomentum(model, data, q, v)

    return bare, lambda: dyn.terms(data, q, v), lambda: pin.computeAllTerms(model, data, q, v)


def step_samples_us(count: int = 20_000, seed: int = 0) -> npt.NDArray[np.float64]:
    """Cost of each of ``count`` single steps of the bare four calls (M, C v, g, centroidal
    momentum), in microseconds: the distribution behind percentiles (p50, p99)."""
    if count < 1:
        raise ValueError(f"count must be at least 1, got {count}")
    bare, _, _ = _bare_step(JimiDynamics(), seed)
    clock = time.perf_counter_ns
    samples = np.empty(count)
    for k in range(count):
        start = clock()
        bare()
        samples[k] = clock() - start
    return samples / 1000.0


def measure(number: int = 20_000, repeat: int = 5, seed: int = 0) -> StepCost:
    """Time the three ways at a random state (the costs hardly depend on the state)."""
    bare, terms, all_terms = _bare_step(JimiDynamics(), seed)

    return StepCost(
        terms_us=_best_us(terms, number, repeat),
        bare_pinocchio_us=_best_us(bare, number, repeat),
        compute_all_terms_us=_best_us(all_terms, number, repeat),
    )


def main(argv: list[str] | None = None) -> None:
    """Print the cost per step."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--number", type=int, default=20_000, help="calls per repeat")
    parser.add_argument("--repeat", type=int, default=5, help="repeats (the best is kept)")
    args = parser.parse_args(argv)
    cost = measure(args.number, args.repeat)
    print(f"JimiDynamics.terms        {cost.terms_us:6.2f} us/step")
    print(f"bare pinocchio (4 calls)  {cost.bare_pinocchio_us:6.2f} us/step")
    print(f"computeAllTerms alone     {cost.compute_all_terms_us:6.2f} us/step")


if __name__ == "__main__":
    main()
