"""pytest configuration: every test process gets LOCALHOST discovery and its own ROS domain."""

from __future__ import annotations

import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tools"))

from ros_helpers import configure_ros_environment  # noqa: E402

configure_ros_environment()
