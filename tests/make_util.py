"""Makefile values as make itself evaluates them, for tests that hold make targets to what they promise."""

from __future__ import annotations

import subprocess
from pathlib import Path


def make_value(name: str, **overrides: str) -> str:
    """A Makefile variable as make itself evaluates it (conditionals and functions included)."""
    args = ["make", "-s", "--no-print-directory", "-C", str(Path(__file__).parents[1])]
    args += ["--eval", "print-%: ; @echo $($*)", f"print-{name}", *(f"{k}={v}" for k, v in overrides.items())]
    return subprocess.run(args, check=True, capture_output=True, text=True).stdout.strip()
