"""Shared fixtures: Warp on the CPU, quiet, and paths to ../shared data."""

from __future__ import annotations

import os
from pathlib import Path

import pytest
import warp as wp

wp.config.log_level = wp.LOG_WARNING
wp.init()

SHARED = Path(os.environ.get("WTRACK_SHARED", Path(__file__).resolve().parents[1] / ".." / "shared")).resolve()


def shared_path(rel: str) -> Path:
    """A path under ../shared, or a skip naming what is missing."""
    p = SHARED / rel
    if not p.exists():
        pytest.skip(f"needs {p} (the project's ../shared data); not present here")
    return p


@pytest.fixture(scope="session")
def device() -> str:
    return "cpu"
