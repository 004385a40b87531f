"""Every dependency key of ``package.xml`` resolves with the real ``rosdep`` for Jazzy on noble.

The README's robot install runs ``rosdep install --from-paths src --ignore-src -y``; one key
without a rule for ``ubuntu:noble`` stops it. Here the same tool (``rosdep``, pinned in
requirements.txt) resolves each key against rosdistro's own rosdep files: the offline
snapshot in ``../shared/rosdistro/`` where it exists (CI and the development machines), the
live rosdistro where the network reaches it, and otherwise the test is skipped, saying why.
rosdep's sources list and cache live in a temporary folder (``ROSDEP_SOURCE_PATH``,
``ROS_HOME``), never in the machine's ``/etc/ros`` or ``~/.ros``.
"""

from __future__ import annotations

import os
import re
import shutil
import subprocess
import sys
import urllib.request
from pathlib import Path

import pytest
from catkin_pkg.package import parse_package

REPO_ROOT = Path(__file__).resolve().parents[1]
SNAPSHOT = REPO_ROOT.parent / "shared" / "rosdistro"
LIVE_ROSDEP = "https://raw.githubusercontent.com/ros/rosdistro/master/rosdep"
LIVE_INDEX = "https://raw.githubusercontent.com/ros/rosdistro/master/index-v4.yaml"
ROSDEP = Path(sys.executable).parent / "rosdep"
PLATFORM = ("--os=ubuntu:noble", "--rosdistro=jazzy")
README_INSTALL = "rosdep install --from-paths src --ignore-src -y"
"""The README's install line (``On a real robot``); the test runs it, simulated."""

pytestmark = pytest.mark.not_on_robot_stack(
    "rosdep is a development tool pinned in requirements.txt only; make test checks the keys")


def _live_rosdistro_reachable() -> bool:
    try:
        with urllib.request.urlopen(LIVE_INDEX, timeout=5) as answer:
            return bool(answer.status == 200)
    except OSError:
        return False


@pytest.fixture(scope="module")
def rosdep_environment(tmp_path_factory: pytest.TempPathFactory) -> dict[str, str]:
    """An environment in which ``rosdep`` reads rosdistro's files and keeps its cache in tmp."""
    if not ROSDEP.is_file():
        pytest.skip(f"no rosdep beside {sys.executable}: pip install -r requirements.txt")
    if SNAPSHOT.is_dir():
        sources, index = f"file://{SNAPSHOT}/rosdep", f"file://{SNAPSHOT}/index-v4.yaml"
    elif _live_rosdistro_reachable():
        sources, index = LIVE_ROSDEP, LIVE_INDEX
    else:
        pytest.skip(f"no rosdistro to resolve against: no offline snapshot at {SNAPSHOT} and "
                    f"{LIVE_INDEX} cannot be reached")
    home = tmp_path_factory.mktemp("rosdep")
    (home / "sources.list.d").mkdir()
    (home / "sources.list.d" / "20-default.list").write_text(
        f"yaml {sources}/base.yaml\nyaml {sources}/python.yaml\n")
    environment = {**os.environ, "ROSDEP_SOURCE_PATH": str(home / "sources.list.d"),
                   "ROS_HOME": str(home / "ros_home"), "ROSDISTRO_INDEX_URL": index,
                   "ROS_PYTHON_VERSION": "3", "ROS_DISTRO": "jazzy"}
    environment.pop("ROS_PACKAGE_PATH", None)
    update = _rosdep(["update", "--rosdistro=jazzy"], environment)
    assert update.returncode == 0, f"rosdep update failed:\n{update.stdout}\n{update.stderr}"
    return environment


def _rosdep(arguments: list[str], environment: dict[str, str],
            cwd: Path = REPO_ROOT) -> subprocess.CompletedProcess[str]:
    return subprocess.run([str(ROSDEP), *arguments], env=environment, cwd=cwd,
                          capture_output=True, text=True, timeout=300, check=False)


def _package_keys() -> list[str]:
    package = parse_package(str(REPO_ROOT / "package.xml"))
    groups = (package.build_depends, package.buildtool_depends, package.build_export_depends,
              package.exec_depends, package.test_depends, package.doc_depends)
    return sorted({dependency.name for group in groups for dependency in group})


def test_every_package_xml_key_resolves_for_jazzy_on_noble(
        rosdep_environment: dict[str, str]) -> None:
    keys = _package_keys()
    assert "rclpy" in keys, keys
    answer = _rosdep(["resolve", *keys, *PLATFORM], rosdep_environment)
    # One "#ROSDEP[key]" block per key: the installer ("#apt", "#pip") and its packages, or
    # nothing when rosdep has no rule (reported on stderr).
    blocks = dict(block.split("]", 1) for block in answer.stdout.split("#ROSDEP[")[1:])
    unresolved = [key for key in keys if not blocks.get(key, "").strip()]
    assert not unresolved, (
        f"package.xml keys without a rosdep rule for ubuntu:noble / jazzy: "
        f"{', '.join(unresolved)}; use a key of rosdistro's rosdep/*.yaml, or leave the "
        f"package to requirements-robot.txt saying why ({answer.stderr.strip()})")
    assert answer.returncode == 0, answer.stderr


def test_the_readme_install_line_installs_every_key(rosdep_environment: dict[str, str],
                                                    tmp_path: Path) -> None:
    readme = (REPO_ROOT / "README.md").read_text(encoding="utf-8")
    assert f"cd ~/ws && {README_INSTALL}" in readme
    assert "export PIP_BREAK_SYSTEM_PACKAGES=1" in readme
    # A workspace holding only this package (the repository's .venv holds other package.xml).
    package = tmp_path / "src" / "clip_state_recognition"
    package.mkdir(parents=True)
    shutil.copy(REPO_ROOT / "package.xml", package / "package.xml")
    arguments = README_INSTALL.split()[1:]
    answer = _rosdep([*arguments, "--simulate", *PLATFORM],
                     {**rosdep_environment, "PIP_BREAK_SYSTEM_PACKAGES": "1"}, cwd=tmp_path)
    assert answer.returncode == 0, f"{README_INSTALL} fails:\n{answer.stdout}\n{answer.stderr}"
    for package_name in ("torch", "torchvision", "deap", "rosbags", "onnxruntime"):
        assert re.search(rf"pip\S* install -U {package_name}$", answer.stdout, re.MULTILINE), (
            f"rosdep would not pip-install {package_name}:\n{answer.stdout}")
