"""The one way the browser tests start Chromium: the system's binary, never a download.

``needs_chromium`` skips a test (or a module, as ``pytestmark``) when Debian's ``chromium``
is not installed; ``launch`` starts it headless with the flags CI uses; the ``browser``
fixture in conftest.py is one launched browser per test, closed when the test ends.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import pytest

from bench.chromium import CHROMIUM, CHROMIUM_ARGS

if TYPE_CHECKING:
    from playwright.async_api import Browser, Playwright

__all__ = ["ARGS", "CHROMIUM", "launch", "needs_chromium"]

ARGS = list(CHROMIUM_ARGS)
needs_chromium = pytest.mark.skipif(
    not CHROMIUM.exists(), reason=f"needs Chromium at {CHROMIUM} (apt-get install chromium)"
)


async def launch(pw: Playwright) -> Browser:
    """Chromium, headless, from the system's binary."""
    return await pw.chromium.launch(executable_path=str(CHROMIUM), args=ARGS)
