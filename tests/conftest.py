"""Shared fixtures."""

from __future__ import annotations

import os
from collections.abc import AsyncIterator
from pathlib import Path
from typing import TYPE_CHECKING

import pytest

if TYPE_CHECKING:
    from playwright.async_api import Browser


@pytest.fixture
def artifacts() -> Path:
    """Where tests leave files for a person to look at (screenshots): ``test-artifacts/``,
    or ``$JIMI_TEST_ARTIFACTS``. Kept after the run, unlike ``tmp_path``."""
    path = Path(os.environ.get("JIMI_TEST_ARTIFACTS", "test-artifacts"))
    path.mkdir(parents=True, exist_ok=True)
    return path


@pytest.fixture
async def browser() -> AsyncIterator[Browser]:
    """One headless Chromium for the test, closed when it ends."""
    from playwright.async_api import async_playwright

    from tests.browser import launch

    async with async_playwright() as pw:
        chromium = await launch(pw)
        yield chromium
        await chromium.close()
