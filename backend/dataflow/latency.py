"""Measures the hot path: ``python -m backend.dataflow.latency [samples]``.

Reports the push -> inline-sink latency through a chain of inline flows (the time from calling
``push`` on a source to a subscriber of the last flow receiving the value) and the cost of a
push to a source with a few inline dependents (fan-out).
"""

from __future__ import annotations

import gc
import sys
from dataclasses import dataclass
from time import perf_counter_ns
from typing import Any

from .flow import Flow
from .graph import Graph


@dataclass(frozen=True, slots=True)
class Latency:
    """Percentiles of one measurement, microseconds."""

    label: str
    """What was measured."""
    p50_us: float
    """Median."""
    p99_us: float
    """99th percentile."""

    def __str__(self) -> str:
        return f"{self.label}: p50 {self.p50_us:.2f} us, p99 {self.p99_us:.2f} us"


def _percentiles(label: str, samples_ns: list[int]) -> Latency:
    ordered = sorted(samples_ns)
    top = len(ordered) - 1
    return Latency(label, ordered[round(0.5 * top)] / 1e3, ordered[round(0.99 * top)] / 1e3)


def chain_latency(length: int = 5, samples: int = 20_000) -> Latency:
    """Push -> sink latency through ``length`` inline flows, each ``x + 1``."""
    graph = Graph()
    source = graph.source("src")
    last: Flow[Any] = source
    for i in range(length):
        last = graph.flow(_inc, inputs=[last], name=f"f{i}")
    arrived: list[int] = [0]

    def sink(_: object) -> None:
        arrived[0] = perf_counter_ns()

    graph.subscribe(last, sink)
    out: list[int] = []
    gc.disable()  # collector pauses are real but not what this measures
    try:
        for i in range(samples):
            start = perf_counter_ns()
            source.push(float(i))
            out.append(arrived[0] - start)
    finally:
        gc.enable()
    return _percentiles(f"push -> sink through {length} inline flows", out[samples // 10 :])


def fanout_push_cost(dependents: int = 3, samples: int = 20_000) -> Latency:
    """Time of ``push`` on a source read by ``dependents`` inline flows."""
    graph = Graph()
    source = graph.source("src")
    for i in range(dependents):
        graph.flow(_inc, inputs=[source], name=f"f{i}")
    out: list[int] = []
    gc.disable()
    try:
        for i in range(samples):
            start = perf_counter_ns()
            source.push(float(i))
            out.append(perf_counter_ns() - start)
    finally:
        gc.enable()
    return _percentiles(
        f"push to a source with {dependents} inline dependents", out[samples // 10 :]
    )


def _inc(x: float) -> float:
    return x + 1.0


def main(argv: list[str] | None = None) -> int:
    """Print the measurements."""
    args = sys.argv[1:] if argv is None else argv
    samples = int(args[0]) if args else 20_000
    print(chain_latency(5, samples))
    print(chain_latency(10, samples))
    print(fanout_push_cost(3, samples))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
