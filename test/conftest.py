"""pytest configuration shared by every test module.

- marker ``ros``: tests that need rclpy (in-process nodes or node processes);
  they are skipped, with the reason, when rclpy cannot be imported;
- marker ``realtime``: tests whose verdict depends on the host's timing;
- marker ``slow``: tests over ~3 s on this 2-core machine; among ``ros`` tests,
  where starting a node process alone takes 2-6 s, only those over ~10 s;
  ``make test-fast`` runs ``-m "not ros and not realtime and not slow"``,
  ``make test`` runs all;
- fixture ``ros_env``: a :class:`ros_harness.RosEnv` per test (own leased
  ROS_DOMAIN_ID, LOCALHOST discovery, AMENT_PREFIX_PATH=sys.prefix in
  os.environ and in the subprocess environment); every process and probe it
  started is stopped at teardown.
"""
from __future__ import annotations

import os
import sys

import pytest

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))

try:
    import rclpy  # noqa: F401
    RCLPY_ERROR: str | None = None
except Exception as err:  # ImportError, or a broken LD_LIBRARY_PATH (OSError)
    RCLPY_ERROR = f"rclpy not importable ({type(err).__name__}: {err})"


def pytest_configure(config: pytest.Config) -> None:
    config.addinivalue_line("markers", "ros: needs rclpy (ROS 2 Jazzy); skipped if it cannot be imported")
    config.addinivalue_line("markers", "realtime: runs a realtime session or a wall-clock-timed loop; "
                            "its verdict depends on the host's timing")
    config.addinivalue_line("markers", "slow: takes over ~3 s on a 2-core machine (a CLI process, a study, "
                            "an exhaustive sweep); left out of make test-fast")


def pytest_collection_modifyitems(config: pytest.Config, items: list[pytest.Item]) -> None:
    if RCLPY_ERROR is None:
        return
    skip = pytest.mark.skip(reason=RCLPY_ERROR)
    for item in items:
        if "ros" in item.keywords:
            item.add_marker(skip)


@pytest.fixture
def ros_env(tmp_path, monkeypatch):
    if RCLPY_ERROR is not None:
        pytest.skip(RCLPY_ERROR)
    from ros_harness import RosEnv
    env = RosEnv(tmp_path, monkeypatch)
    try:
        yield env
    finally:
        env.close()
