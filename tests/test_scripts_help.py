"""``--help`` of every command in scripts/ answers at once, with its usage, and sets nothing up."""

from __future__ import annotations

import os
import subprocess
import time

import pytest
from ros_helpers import REPO

SCRIPTS = sorted(p.name for p in (REPO / "scripts").iterdir() if p.is_file() and os.access(p, os.X_OK))
LIMIT_S = 30.0
"""Not a speed target (about 2 s on a quiet machine; 4 s seen under load): a --help that set up the
workspace or imported the whole stack would take minutes."""
SLOW_HELP: dict[str, str] = {}
"""Commands whose --help is known to take longer, and why (their usage is still checked)."""


def test_every_command_is_checked() -> None:
    assert {"demo", "launch", "fault", "monitor", "experiment", "setup", "test"} <= set(SCRIPTS)


@pytest.mark.parametrize("script", SCRIPTS)
def test_help_answers_at_once(script: str) -> None:
    install = REPO / "ros2_ws" / "install"
    stamp = install / ".gn-build.sha256"
    before = stamp.stat().st_mtime if stamp.exists() else None
    started = time.monotonic()
    done = subprocess.run([str(REPO / "scripts" / script), "--help"], capture_output=True, text=True, timeout=60)
    seconds = time.monotonic() - started
    assert done.returncode == 0, done.stdout + done.stderr
    assert "usage" in done.stdout.lower(), done.stdout
    assert "[setup]" not in done.stdout + done.stderr  # nothing set up (scripts/demo and scripts/test run it otherwise)
    assert (stamp.stat().st_mtime if stamp.exists() else None) == before
    if script not in SLOW_HELP:
        assert seconds < LIMIT_S, f"scripts/{script} --help took {seconds:.1f} s"
