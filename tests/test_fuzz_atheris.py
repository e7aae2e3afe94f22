"""Coverage-guided fuzzing (atheris, libFuzzer) of the protocol decoder and of the websocket
message parser, time-boxed, from the seed corpora kept in ``tests/fuzz/corpus/``.

``JIMI_FUZZ_SECONDS`` sets each target's time box (default 20 s; CI runs 60). New inputs
the fuzzer finds go to a temporary directory, never into the repository's corpus; a crash
leaves its input there and fails with the fuzzer's report.
"""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest

pytest.importorskip("atheris", reason="atheris is in the test extra (Linux, CPython 3.11)")

CORPUS = Path(__file__).parent / "fuzz" / "corpus"
SECONDS = int(os.environ.get("JIMI_FUZZ_SECONDS", "20"))


@pytest.mark.timeout(SECONDS + 90)
@pytest.mark.parametrize(("target", "corpus"), [("protocol", "protocol"), ("messages", "messages")])
def test_fuzz_target_survives_its_time_box(target: str, corpus: str, tmp_path: Path) -> None:
    found = tmp_path / "found"
    found.mkdir()
    env = {**os.environ, "PYTHONPATH": os.pathsep.join(sys.path)}
    run = subprocess.run(
        [
            sys.executable,
            "-m",
            f"tests.fuzz.fuzz_{target}",
            f"-max_total_time={SECONDS}",
            "-timeout=5",
            "-rss_limit_mb=1024",
            f"-artifact_prefix={tmp_path}/",
            str(found),
            str(CORPUS / corpus),
        ],
        capture_output=True,
        text=True,
        env=env,
        timeout=SECONDS + 60,
        check=False,
    )
    report = run.stderr[-4000:]
    assert run.returncode == 0, report
    assert "Done" in run.stderr and "runs in" in run.stderr, report
    assert not list(tmp_path.glob("crash-*")), report
