"""The core runs without ROS 2: importing a module outside ``clip_state_recognition.ros``
loads none of it (the ``rclpy`` import-linter contract checks the direct imports).

The benchmark sections that start and feed live nodes (``bench.node``, ``bench.node_backends``,
``bench.node_reuse``, ``bench.cameras``) are ROS programs too; ``make bench`` imports each
section only when it runs. ``__main__`` modules are programs, not imported.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

REPO = Path(__file__).resolve().parents[2]
NODE_BENCHMARKS = ("bench.node", "bench.node_backends", "bench.node_reuse", "bench.cameras")
ROS_MODULES = ("rclpy", "rcl_interfaces", "rosidl_runtime_py", "sensor_msgs", "std_msgs",
               "std_srvs", "diagnostic_msgs", "builtin_interfaces")

PROBE = f"""
import importlib, json, pkgutil, sys
import clip_state_recognition as package
ros = {ROS_MODULES!r}
report = {{"modules": [], "culprits": {{}}, "failed": {{}}}}
for info in pkgutil.walk_packages(package.__path__, package.__name__ + "."):
    name = info.name
    if name.startswith(package.__name__ + ".ros") or name.endswith(".__main__") or \
            name.removeprefix(package.__name__ + ".") in {NODE_BENCHMARKS!r}:
        continue
    before = {{m for m in sys.modules if m.split(".")[0] in ros}}
    try:
        importlib.import_module(name)
    except Exception as error:
        report["failed"][name] = f"{{type(error).__name__}}: {{error}}"
        continue
    report["modules"].append(name)
    added = sorted({{m for m in sys.modules if m.split(".")[0] in ros}} - before)
    if added:
        report["culprits"][name] = added[:5]
print(json.dumps(report))
"""


def test_no_core_module_imports_ros():
    env = {**os.environ, "OMP_NUM_THREADS": "1", "PYTHONPATH": str(REPO)}
    done = subprocess.run([sys.executable, "-c", PROBE], capture_output=True, text=True,
                          env=env, cwd=REPO, timeout=600)
    assert done.returncode == 0, done.stderr[-3000:]
    report = json.loads(done.stdout.strip().splitlines()[-1])
    assert "clip_state_recognition.core.image_decode" in report["modules"]
    assert "clip_state_recognition.usecases.scoring" in report["modules"]
    assert len(report["modules"]) >= 10
    assert report["culprits"] == {}, f"core modules that import ROS: {report['culprits']}"
    assert report["failed"] == {}, f"core modules that fail to import: {report['failed']}"
