"""Identification from a 20 s chirp recorded through the real driver, on random truths.

Each run draws new truths (the seed is printed in every failure message; set
``JIMI_IDENT_SEED`` to replay one), starts ``jimi emulate --params`` on loopback with them
(its own process, as an operator would: an emulator thread in this process would share the
interpreter with the recording host), records 20 s of chirp to an .rrd with
``console.recording.record``, and identifies from the file. Costs about 30 s (the recording
runs in real time).
"""

from __future__ import annotations

import asyncio
import json
import os
import secrets
import subprocess
import sys
from pathlib import Path

import pytest

from bench.identify_draws import CHECKED, expected, start_belief, truth_toml
from console.cli import main as jimi
from console.recording import identify_recording, record
from sim.params import load_params


@pytest.mark.timeout(120)
def test_identification_recovers_random_truths_from_a_recorded_chirp(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    seed = int(os.environ.get("JIMI_IDENT_SEED") or secrets.randbits(32))
    where = f"(seed {seed}: rerun with JIMI_IDENT_SEED={seed})"
    params_file = tmp_path / "truth.toml"
    params_file.write_text(truth_toml(seed), encoding="utf-8")
    truth = load_params(params_file)  # what `jimi emulate --params` reads
    rrd = tmp_path / "chirp.rrd"
    emulate = [
        sys.executable, "-m", "console.cli", "emulate", "--scenario", "bench",
        "--host", "127.0.0.1", "--port", "0", "--flash-dir", str(tmp_path),
        "--params", str(params_file),
    ]  # fmt: skip
    proc = subprocess.Popen(emulate, stdout=subprocess.PIPE, text=True)
    try:
        assert proc.stdout is not None
        announced = json.loads(proc.stdout.readline())
        endpoint = (announced["host"], int(announced["port"]))
        summary = asyncio.run(record([endpoint], 20.0, "chirp", rrd))
    finally:
        proc.terminate()
        proc.wait(10)
    (board,) = summary["boards"].values()
    assert board["lost_frames"] == 0 and board["faults_at_end"] == [], (where, board)
    # The belief knows the geometry (r, p, g1, g2, offsets) and m_l; everything else starts
    # at the panel's defaults, far from the truth.
    belief = start_belief(truth)
    belief_file = tmp_path / "belief.toml"
    belief.save(belief_file)
    result = identify_recording(rrd, params=belief)
    truths = expected(truth)
    assert result["samples"] > 20_000, (where, result)
    # A sample's current and angles are of one instant in the emulator (sim.sea_plant).
    assert result["electrical_lead_samples"] == 0, where
    # Every interval is honest. They are 95 % intervals, so on one random draw each of the
    # eight misses now and then (`jimi bench identify --trials 24` had all eight hold on 21 of
    # 24 draws of independent noise; l_m and b_r, the terms the sensor noise limits, are the
    # ones that miss): a test that demanded all eight hold would fail about one run in eight.
    # The truth must lie within twice the interval's half-width, which an honest interval
    # misses with odds of about 1e-4 per parameter; coverage itself is what the bench counts
    # over many draws.
    for name in CHECKED:
        found = result["parameters"][name]
        value, (low, high) = found["value"], found["ci95"]
        assert value == pytest.approx(truths[name], rel=0.05), (where, name, found)
        assert abs(truths[name] - value) <= (high - low), (where, name, truths[name], found)
    assert result["residual_after_w"] < result["residual_before_w"], where
    capsys.readouterr()
    assert jimi(["identify", str(rrd), "--json", "--params", str(belief_file)]) == 0
    assert json.loads(capsys.readouterr().out) == json.loads(json.dumps(result)), where
