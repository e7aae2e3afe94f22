"""Record a chirp-excited bench to an .rrd file, then identify the actuator from it.

    python examples/03_record_and_identify.py [OUT.rrd]

The emulated plant's true resistance is 1.2 ohm while the panel's belief is 2.64 ohm:
identification from the recording finds the truth and closes the power balance.
"""

from __future__ import annotations

import asyncio
import sys
import tempfile
from pathlib import Path

from console.recording import identify_recording, record
from sim.server import EmulatorServer


def main(argv: list[str]) -> int:
    with tempfile.TemporaryDirectory() as scratch:
        out = Path(argv[0]) if argv else Path(scratch) / "bench.rrd"
        with EmulatorServer("bench", port=0, flash_dir=Path(scratch)) as server:
            _, host, port = server.endpoints[0]
            summary = asyncio.run(record([(host, port)], 8.0, "chirp", out))
        board = summary["boards"]["Bench"]
        print(f"recorded {board['frames']} frames to {out.name}, {board['lost_frames']} lost")
        result = identify_recording(out)
        for name in ("r_m", "k_t", "l_m", "b_r"):
            item = result["parameters"][name]
            low, high = item["ci95"]
            print(f"  {name:4} = {item['value']:.4g}  (95 % {low:.4g} .. {high:.4g})")
        before, after = result["residual_before_w"], result["residual_after_w"]
        print(f"power balance error: {before:.3f} W with the panel's belief, {after:.3f} W after")
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
