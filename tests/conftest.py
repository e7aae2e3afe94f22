"""Shared fixtures."""

from __future__ import annotations

import os
from pathlib import Path

import pytest


@pytest.fixture
def artifacts() -> Path:
    """Where tests leave files for a person to look at (screenshots): ``test-artifacts/``,
    or ``$JIMI_TEST_ARTIFACTS``. Kept after the run, unlike ``tmp_path``."""
    path = Path(os.environ.get("JIMI_TEST_ARTIFACTS", "test-artifacts"))
    path.mkdir(parents=True, exist_ok=True)
    return path
