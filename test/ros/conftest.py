"""Real ROS 2 tests: the package built with colcon, its executables run over real Fast DDS.

Fixtures:
  * ``ros_install``: ``colcon build`` of this repository into a temporary workspace, once per
    session; its install prefix, Python path and executables.
  * ``ros_env``: the environment a process started from that workspace needs (what
    ``source install/setup.bash`` gives), with this session's ``ROS_DOMAIN_ID``, one torch
    thread and no network.
  * ``ros_helper``: an rclpy node of the test process, spun in a background thread, with
    helpers to wait for messages and call services.
  * ``start_node``: starts an installed executable and stops it at the end of the test.
  * ``torch_offline``: the demo bag decided offline by torch fp32 on the fixture model with
    ``recognizers/fixture/`` (the reference the other encoders' nodes are compared with).

Each session uses its own DDS domain, limited to this host, so concurrent test runs do not
see each other's topics.
"""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import pytest

REPO = Path(__file__).resolve().parents[2]
PACKAGE = "clip_state_recognition"

if "ROS_DOMAIN_ID" not in os.environ:
    os.environ["ROS_DOMAIN_ID"] = str(1 + os.getpid() % 101)
os.environ.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
os.environ.setdefault("RCUTILS_COLORIZED_OUTPUT", "0")

from ros_support import NodeProcess, RosInstall, evaluate_demo_bag, launch_node  # noqa: E402 - rclpy after the domain is set

from clip_state_recognition.ros.spinning_node import SpinningNode  # noqa: E402


@pytest.fixture(scope="session")
def ros_install(tmp_path_factory: pytest.TempPathFactory) -> RosInstall:
    """Build the package with colcon into a temporary workspace (once per session)."""
    workspace = tmp_path_factory.mktemp("colcon_ws")
    command = [sys.executable, "-m", "colcon", "--log-base", str(workspace / "log"), "build",
               "--base-paths", str(REPO), "--build-base", str(workspace / "build"),
               "--install-base", str(workspace / "install")]
    done = subprocess.run(command, cwd=workspace, capture_output=True, text=True, timeout=300)
    if done.returncode != 0:
        pytest.fail(f"colcon build failed ({done.returncode}):\n{done.stdout}\n{done.stderr}")
    prefix = workspace / "install" / PACKAGE
    version = f"python{sys.version_info.major}.{sys.version_info.minor}"
    return RosInstall(prefix=prefix, site_packages=prefix / "lib" / version / "site-packages",
                      lib=prefix / "lib" / PACKAGE, share=prefix / "share" / PACKAGE)


@pytest.fixture(scope="session")
def ros_env(ros_install: RosInstall) -> dict[str, str]:
    """Environment of a process run from the colcon install (this session's domain)."""
    env = dict(os.environ)
    env["PYTHONPATH"] = os.pathsep.join(
        [str(ros_install.site_packages)] + [p for p in [env.get("PYTHONPATH")] if p])
    env["AMENT_PREFIX_PATH"] = os.pathsep.join(
        [str(ros_install.prefix)] + [p for p in [env.get("AMENT_PREFIX_PATH")] if p])
    env.update({"OMP_NUM_THREADS": "1", "PYTHONUNBUFFERED": "1", "HF_HUB_OFFLINE": "1",
                "RCUTILS_COLORIZED_OUTPUT": "0"})
    return env


class RosHelper(SpinningNode):
    """A node of the test process (own context), spun in a background thread."""

    def __init__(self) -> None:
        super().__init__("test_harness")

    @staticmethod
    def wait_for(predicate: Callable[[], Any], timeout: float, *, what: str) -> Any:
        """Poll ``predicate`` until it returns something truthy; fail after ``timeout`` s."""
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            value = predicate()
            if value:
                return value
            time.sleep(0.01)
        pytest.fail(f"timed out after {timeout} s waiting for {what}")

    def collect(self, message_type: Any, topic: str, qos: Any = 10) -> list[Any]:
        """Subscribe ``topic``; returns the list that fills with every message received."""
        received: list[Any] = []
        self.node.create_subscription(message_type, topic, received.append, qos)
        return received

    def call(self, service_type: Any, name: str, request: Any, *, timeout: float = 30.0
             ) -> Any:
        """Call a service (waiting for it to appear) and return its response."""
        client = self.node.create_client(service_type, name)
        try:
            if not client.wait_for_service(timeout_sec=timeout):
                pytest.fail(f"service {name} did not appear within {timeout} s")
            future = client.call_async(request)
            self.wait_for(future.done, timeout, what=f"the answer of {name}")
            return future.result()
        finally:
            self.node.destroy_client(client)



@pytest.fixture(scope="session")
def ros_helper() -> Iterator[RosHelper]:
    """An rclpy node in the test process (own context, background executor)."""
    helper = RosHelper()
    yield helper
    helper.close()


@pytest.fixture
def start_node(ros_install: RosInstall, ros_env: dict[str, str], tmp_path: Path
               ) -> Iterator[Callable[..., NodeProcess]]:
    """Start installed executables for one test; any still running are stopped after it."""
    started: list[NodeProcess] = []

    def start(ros_arguments: list[str], **options: Any) -> NodeProcess:
        node = launch_node(ros_install, ros_env, tmp_path, ros_arguments,
                           label=f"node{len(started)}", **options)
        started.append(node)
        return node

    yield start
    for node in started:
        if node.alive():
            node.stop(signal.SIGTERM)


@pytest.fixture(scope="session")
def torch_offline() -> Any:
    """The demo bag decided offline by torch fp32 (the reference), per header stamp
    (:func:`ros_support.evaluate_demo_bag`)."""
    return evaluate_demo_bag()
