"""Shared pytest fixtures for the models tests."""

from __future__ import annotations

import os
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[2]


@pytest.fixture(scope="session")
def simulator() -> list[str]:
    """How to run ``ecofusion-sim`` (``$ECOFUSION_SIM``, else a built binary); skips the test without one."""
    if os.environ.get("ECOFUSION_SIM"):
        return os.environ["ECOFUSION_SIM"].split()
    for p in (REPO / "target" / "release" / "ecofusion-sim", REPO / "target" / "debug" / "ecofusion-sim"):
        if p.is_file() and os.access(p, os.X_OK):
            return [str(p)]
    pytest.skip("no ecofusion-sim binary (cargo build --release -p ecofusion-drivers, or set ECOFUSION_SIM)")
