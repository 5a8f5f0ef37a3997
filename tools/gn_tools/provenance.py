"""Where a result came from: the repo's commit and the machine, for every results file a tool writes."""

from __future__ import annotations

import os
import platform
import socket
import subprocess

from gn_tools.paths import REPO


def commit() -> str:
    """The repo's HEAD (short hash), ``+dirty`` when tracked files have uncommitted changes; ``unknown``
    outside a git checkout."""
    try:
        head = subprocess.run(
            ["git", "-C", str(REPO), "rev-parse", "--short", "HEAD"], capture_output=True, text=True, check=True
        ).stdout.strip()
        changed = subprocess.run(
            ["git", "-C", str(REPO), "status", "--porcelain", "--untracked-files=no"],
            capture_output=True,
            text=True,
            check=True,
        ).stdout.strip()
    except (OSError, subprocess.CalledProcessError):
        return "unknown"
    return head + ("+dirty" if changed else "")


def machine() -> dict[str, object]:
    """Host name, platform, CPU count and Python version."""
    return {
        "host": socket.gethostname(),
        "platform": platform.platform(),
        "cpus": os.cpu_count(),
        "python": platform.python_version(),
    }
