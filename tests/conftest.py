"""pytest configuration: every test process gets LOCALHOST discovery and its own ROS domain.

Each test module runs on a domain of its own (``module_domain``, automatic): a module whose tests
SIGKILL nodes (``test_chaos.py``) leaves their DDS leftovers on its domain, not the next module's.

Fixture ``ros_context``: rclpy init/shutdown around one test.
"""

from __future__ import annotations

import os
import sys
from pathlib import Path

import pytest

sys.path.insert(0, str(Path(__file__).resolve().parent))
sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tools"))

from ros_helpers import configure_ros_environment  # noqa: E402

configure_ros_environment()
_modules_started = 0


@pytest.fixture(scope="module", autouse=True)
def module_domain():  # noqa: ANN201
    """A ROS domain for this module's tests, its nodes and its module-scoped fixtures (set first)."""
    global _modules_started
    previous = os.environ["ROS_DOMAIN_ID"]
    _modules_started += 1
    domain = configure_ros_environment(_modules_started)
    yield domain
    os.environ["ROS_DOMAIN_ID"] = previous


@pytest.fixture
def ros_context():  # noqa: ANN201
    """rclpy initialised for one test (nodes made in it must be destroyed before it ends), then shut down."""
    import rclpy  # here, not at the top: most tests never need rclpy

    rclpy.init()
    yield
    rclpy.shutdown()
