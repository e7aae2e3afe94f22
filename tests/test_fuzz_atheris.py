"""Coverage-guided fuzzing (atheris, libFuzzer) of the protocol decoder and of the websocket
message parser, time-boxed, from the seed corpora kept in ``tests/fuzz/corpus/``.

``JIMI_FUZZ_SECONDS`` sets each target's time box (default 20 s; CI runs 60); the two run at
once, one per core. New inputs the fuzzer finds go to a temporary directory, never into the
repository's corpus; a crash leaves its input there and fails with the fuzzer's report.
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


TARGETS = {"protocol": "protocol", "messages": "messages"}
"""Each fuzz target and the seed corpus it starts from."""


@pytest.mark.timeout(SECONDS + 90)
def test_fuzz_targets_survive_their_time_boxes(tmp_path: Path) -> None:
    # Both targets run at once, one per core: each gets its whole time box, and the suite
    # waits one box instead of two.
    env = {**os.environ, "PYTHONPATH": os.pathsep.join(sys.path)}
    runs: dict[str, tuple[subprocess.Popen[str], Path]] = {}
    try:
        for target, corpus in TARGETS.items():
            out = tmp_path / target
            found = out / "found"
            found.mkdir(parents=True)
            command = [
                sys.executable,
                "-m",
                f"tests.fuzz.fuzz_{target}",
                f"-max_total_time={SECONDS}",
                "-timeout=5",
                "-rss_limit_mb=1024",
                f"-artifact_prefix={out}/",
                str(found),
                str(CORPUS / corpus),
            ]
            log = (out / "stderr").open("w")
            proc = subprocess.Popen(
                command, stdout=subprocess.DEVNULL, stderr=log, text=True, env=env
            )
            log.close()  # the child holds its own copy
            runs[target] = (proc, out)
        for target, (proc, out) in runs.items():
            code = proc.wait(timeout=SECONDS + 60)
            stderr = (out / "stderr").read_text()
            report = f"{target}: {stderr[-4000:]}"
            assert code == 0, report
            assert "Done" in stderr and "runs in" in stderr, report
            assert not list(out.glob("crash-*")), report
    finally:
        for proc, _ in runs.values():
            if proc.poll() is None:
                proc.kill()
                proc.wait()
