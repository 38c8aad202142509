"""Shared fixtures. Simulator-backed fixtures are module-scoped: building a LIBERO env costs seconds."""

from __future__ import annotations

import os
import sys
from pathlib import Path

import pytest
from hypothesis import settings

# Property tests draw the same examples on every run (a failure reproduces; CI does not flake).
settings.register_profile("vla4d", derandomize=True, database=None)
settings.load_profile("vla4d")

# Keep the test run's LIBERO config / caches out of the user's VLA4D_HOME but reuse them across modules.
os.environ.setdefault("VLA4D_HOME", str(Path(__file__).resolve().parents[1] / ".vla4d"))
REPO = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="session")
def repo_root() -> Path:
    return REPO


@pytest.fixture(scope="session")
def python() -> str:
    return sys.executable
