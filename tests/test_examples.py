"""The numbered examples run as they are, against the emulator, and print what they promise."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

EXAMPLES = Path(__file__).resolve().parent.parent / "examples"


def run(name: str, *args: str) -> str:
    done = subprocess.run(
        [sys.executable, str(EXAMPLES / name), *args],
        capture_output=True,
        text=True,
        timeout=90,
        check=False,
    )
    assert done.returncode == 0, done.stderr
    return done.stdout


def test_01_probe_a_board() -> None:
    out = run("01_probe_a_board.py")
    assert "Bench (firmware 1)" in out and "0 lost" in out


def test_02_tune_a_position_step() -> None:
    lines = run("02_tune_a_position_step.py").splitlines()
    assert [line.split(":")[0] for line in lines] == ["P   50000", "P  150000"]
    # Rise times are figures (settling may run past the 1 s window on a loaded machine).
    assert all("rise" in line and "rise    nan" not in line for line in lines)


def test_03_record_and_identify(tmp_path: Path) -> None:
    # With a path the recording is kept (without one it goes to a scratch directory).
    out = run("03_record_and_identify.py", str(tmp_path / "kept.rrd"))
    assert "0 lost" in out and "r_m" in out
    assert (tmp_path / "kept.rrd").is_file()
