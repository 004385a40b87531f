"""The demo as installed by colcon: no source checkout, data from the share folder."""

from __future__ import annotations

import subprocess
import sys

import pytest

from clip_state_recognition.core.model_spec import ModelSpec

STATES = ("door_open", "light_on", "water_running", "display_on", "kitchen_clean")
# slow: it runs the whole demo (six replays of lap 2): make test-slow, which CI runs.
pytestmark = [pytest.mark.slow,
              pytest.mark.skipif(ModelSpec.fixture().weights_path() is None,
                                 reason="the fixture model is missing (make fixture-model)")]


def installed_env(ros_install, ros_env) -> dict[str, str]:
    """The colcon install's environment with only the installed package on the path."""
    return {**ros_env, "PYTHONPATH": str(ros_install.site_packages)}


def test_the_installed_demo_finds_its_data_in_the_share_folder(ros_install, ros_env, tmp_path):
    probe = ("from clip_state_recognition.demo import files as demo\n"
             "print(demo.SOURCE)\nprint(demo.DEFAULT_BAG)\nprint(demo.DEFAULT_LABELS)\n"
             "print(demo.DEFAULT_RECOGNIZERS)\nprint(demo.installed_node_prefix())")
    done = subprocess.run([sys.executable, "-c", probe], cwd=tmp_path, capture_output=True,
                          text=True, env=installed_env(ros_install, ros_env), timeout=60)
    assert done.returncode == 0, done.stderr
    source, bag, labels, recognizers, prefix = done.stdout.split()
    assert source == "None", "the installed module must not take site-packages for a checkout"
    share = ros_install.share.resolve()
    assert bag == str(share / "data" / "demo_patrol" / "patrol_bag")
    assert (share / "data" / "demo_patrol" / "patrol_bag" / "metadata.yaml").is_file()
    assert labels == str(share / "data" / "demo_patrol" / "labels.yaml")
    assert recognizers == str(share / "recognizers" / "fixture")
    assert any((share / "recognizers" / "fixture").glob("*.yaml"))
    assert prefix == str(ros_install.prefix.resolve())


def test_the_installed_demo_fits_on_lap_1_and_replays_lap_2_through_the_installed_node(
        ros_install, ros_env, tmp_path):
    done = subprocess.run([sys.executable, "-m", "clip_state_recognition.demo", "--rate", "8"],
                          cwd=tmp_path, capture_output=True, text=True,
                          env=installed_env(ros_install, ros_env), timeout=480)
    assert done.returncode == 0, done.stdout[-3000:] + done.stderr[-3000:]
    assert "no source checkout: using the installed clip_state_recognition" in done.stdout
    assert "fitting a recognizer per labelled state on lap 1" in done.stdout
    assert done.stdout.count("accuracy of its published states") == 6, "six replays of lap 2"
    table = done.stdout.split("lap 2, through the live node", 1)[1]
    header = table.splitlines()[1].split()
    assert header == ["state", "fitted", "fitted+filter", "fitted+gate", "shipped",
                      "shipped+filter", "shipped+gate"]
    for name in STATES:
        assert name in table, f"{name} missing from the accuracy table:\n{table}"
    assert "with the recognizers fitted on lap 1, filter off): met" in table, table
    assert "right within 2 frames of coming into view): met" in table, table
