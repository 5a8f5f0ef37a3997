"""Helpers for tests that start the installed executables and talk to them over real DDS.

Every test process picks its own ROS_DOMAIN_ID (discovery stays on loopback) so that parallel
runs and the user's own nodes never see each other.
"""

from __future__ import annotations

import os
import signal
import subprocess
import time
from collections.abc import Callable
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
INSTALL = REPO / "ros2_ws" / "install"


def isolated_domain_id() -> int:
    """A domain id of this test process (1..100 are used by env.sh; tests use 101..200)."""
    return 101 + os.getpid() % 100


def configure_ros_environment() -> int:
    """Set LOCALHOST discovery and this process's domain; call before ``rclpy.init``."""
    domain = isolated_domain_id()
    os.environ["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
    os.environ["ROS_DOMAIN_ID"] = str(domain)
    return domain


def executable(package: str, name: str) -> Path:
    path = INSTALL / package / "lib" / package / name
    if not path.exists():
        raise FileNotFoundError(f"{path} is not built: run scripts/setup")
    return path


def start_node(
    package: str, name: str, parameters: dict[str, object] | None = None, log_path: Path | None = None
) -> subprocess.Popen:
    """Start an installed executable with ``-p name:=value`` parameters in its own process group."""
    command = [str(executable(package, name)), "--ros-args"]
    for key, value in (parameters or {}).items():
        if isinstance(value, bool):
            value = "true" if value else "false"
        command += ["-p", f"{key}:={value}"]
    env = dict(os.environ)
    env["PYTHONUNBUFFERED"] = "1"
    output = open(log_path, "w") if log_path else subprocess.DEVNULL  # noqa: SIM115 (closed by the OS at exit)
    return subprocess.Popen(command, env=env, stdout=output, stderr=subprocess.STDOUT, start_new_session=True)


def stop_node(process: subprocess.Popen, timeout: float = 10.0, sig: int = signal.SIGTERM) -> int:
    """Signal the process group and wait; SIGKILL after ``timeout``. Returns the exit code."""
    if process.poll() is None:
        try:
            os.killpg(process.pid, sig)
        except ProcessLookupError:
            pass
        try:
            process.wait(timeout)
        except subprocess.TimeoutExpired:
            os.killpg(process.pid, signal.SIGKILL)
            process.wait(5)
    return process.returncode


def spin_until(node, condition: Callable[[], bool], timeout: float, executor=None) -> bool:  # noqa: ANN001
    """Spin ``node`` until ``condition()`` holds or ``timeout`` seconds pass."""
    import rclpy

    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if condition():
            return True
        if executor is not None:
            executor.spin_once(timeout_sec=0.05)
        else:
            rclpy.spin_once(node, timeout_sec=0.05)
    return condition()
