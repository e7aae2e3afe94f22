"""Where the browser benchmarks and tests find Chromium, and how they start it.

The system's binary (Debian's ``chromium`` package), never a downloaded one, with the flags
a headless CI machine needs. A leaf module: the tests' shared launcher imports it without
pulling in the console.
"""

from __future__ import annotations

from pathlib import Path
from typing import Final

CHROMIUM: Final = Path("/usr/bin/chromium")
CHROMIUM_ARGS: Final = (
    "--headless",
    "--no-sandbox",
    "--disable-gpu",
    "--disable-background-networking",
)
