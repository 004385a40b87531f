"""The demo's processes: colcon build, the node and replay command lines, stopping them."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
from pathlib import Path
from typing import Any

from clip_state_recognition.errors import ClipStateError
from clip_state_recognition.demo.files import NODE_NAME, PACKAGE, REPO_ROOT
from clip_state_recognition.demo.config import DemoConfig, IMAGE_TOPIC


def _colcon() -> list[str]:
    candidate = Path(sys.executable).parent / "colcon"
    if candidate.is_file():
        return [str(candidate)]
    try:
        import colcon_core  # noqa: F401
    except ImportError as err:
        raise ClipStateError("colcon is not installed; run 'make venv' (it installs "
                             "colcon-common-extensions)") from err
    return [sys.executable, "-m", "colcon"]


def build_workspace(workspace: Path, *, source: Path = REPO_ROOT) -> Path:
    """Build and install the package with colcon; returns the package's install prefix."""
    workspace.mkdir(parents=True, exist_ok=True)
    command = [*_colcon(), "--log-base", str(workspace / "log"), "build",
               "--base-paths", str(source), "--build-base", str(workspace / "build"),
               "--install-base", str(workspace / "install"), "--packages-select", PACKAGE]
    result = subprocess.run(command, cwd=source, capture_output=True, text=True, check=False)
    if result.returncode != 0:
        tail = "\n".join((result.stdout + result.stderr).strip().splitlines()[-15:])
        raise ClipStateError(f"colcon build failed (exit {result.returncode}):\n{tail}")
    return installed_prefix(workspace)


def installed_prefix(workspace: Path) -> Path:
    """The install prefix of the package in ``workspace`` (``ClipStateError`` if none)."""
    prefix = workspace / "install" / PACKAGE
    if not (prefix / "lib" / PACKAGE / NODE_NAME).is_file():
        raise ClipStateError(f"no installed {NODE_NAME} under {prefix}; build first (drop "
                             "--no-build)")
    return prefix


def node_environment(prefix: Path, *, domain_id: int | None) -> dict[str, str]:
    """The environment of an installed package's processes (what ``setup.bash`` would set)."""
    environment = dict(os.environ)
    site = sorted((prefix / "lib").glob("python3*/site-packages"))
    paths = [str(path) for path in site] + [environment.get("PYTHONPATH", "")]
    environment["PYTHONPATH"] = os.pathsep.join(path for path in paths if path)
    environment["AMENT_PREFIX_PATH"] = os.pathsep.join(
        path for path in (str(prefix), environment.get("AMENT_PREFIX_PATH", "")) if path)
    environment.setdefault("OMP_NUM_THREADS", "1")
    environment["PYTHONUNBUFFERED"] = "1"
    if domain_id is not None:
        environment["ROS_DOMAIN_ID"] = str(domain_id)
    return environment


def node_command(prefix: Path, config: DemoConfig) -> list[str]:
    """The command line that starts the installed node for the demo."""
    model = config.model
    parameters = [
        f"image_topic:={IMAGE_TOPIC}", "compressed:=true", "image_reliability:=reliable",
        "recognizers:=[{}]".format(", ".join(f"'{path.resolve()}'"
                                              for path in config.recognizer_paths)),
        f"model_name:={model.name}", f"model_pretrained:={model.pretrained or 'none'}",
        # fp32: only fp32 matches the offline evaluation exactly on every CPU.
        "device:=cpu", "precision:=fp32"]
    if model.config is not None:
        parameters.append(f"model_config:={Path(model.config).resolve()}")
    if model.checkpoint is not None:
        parameters.append(f"model_checkpoint:={Path(model.checkpoint).resolve()}")
    parameters += config.node_parameters
    command = [str(prefix / "lib" / PACKAGE / NODE_NAME), "--ros-args"]
    for parameter in parameters:
        command += ["-p", parameter]
    return command


def replay_command(config: DemoConfig) -> list[str]:
    """The command line of the replay (``clip-state replay`` as a module)."""
    window = ["--start", f"{config.start_s:g}"]
    if config.stop_s is not None:
        window += ["--stop", f"{config.stop_s:g}"]
    return [sys.executable, "-m", "clip_state_recognition.ros.replay_node", str(config.bag),
            "--topic", IMAGE_TOPIC, "--rate", f"{config.rate:g}", "--wait-for-subscribers",
            "1", "--wait-timeout", "60", "--start-delay", "1.0", "--quiet", *window]


def stop_process(process: subprocess.Popen[Any] | None, *, timeout_s: float = 15.0) -> None:
    if process is None or process.poll() is not None:
        return
    process.send_signal(signal.SIGINT)
    try:
        process.wait(timeout=timeout_s)
    except subprocess.TimeoutExpired:
        process.kill()
        process.wait(timeout=5)


def log_tail(path: Path, lines: int = 12) -> str:
    try:
        return "\n".join(path.read_text(errors="replace").strip().splitlines()[-lines:])
    except OSError:
        return "(no log)"
