"""The labeler's HTTP server on the demo bag, over real sockets (urllib and http.client).

What a user (or the page) sees: the bag's frames and times, frames as JPEG, the labels file
round-tripping through Save, and every bad request answered with a 4xx and a message,
never a traceback and never a write.
"""

from __future__ import annotations

import http.client
import json
import os
import signal
import subprocess
import sys
import urllib.error
import urllib.request

import cv2
import numpy as np
import pytest
import yaml
from labeler_support import (
    DEMO_BAG,
    DEMO_LABELS,
    DEMO_TRUTH,
    DOOR,
    FIXTURE_RECOGNIZERS,
    FRAMES,
    REPO,
)

from clip_state_recognition.bags.labels import load_labels, parse_labels
from clip_state_recognition.cli.main import build_parser
from clip_state_recognition.cli.main import main as clip_state
from clip_state_recognition.cli.model_options import embedder_from_args
from clip_state_recognition.core.model_spec import ModelSpec
from clip_state_recognition.labeler.label_json import (
    laps_from_bag_start,
    page_labels,
    truth_from_page,
)
from clip_state_recognition.labeler.sources import index_bag_frames

FIXTURE = ModelSpec.fixture()
START_NS = 1_700_000_000_000_000_000
PERIOD_S = 0.25


def get(url: str) -> tuple[int, bytes, str]:
    try:
        with urllib.request.urlopen(url, timeout=10) as answer:
            return answer.status, answer.read(), answer.headers.get("Content-Type", "")
    except urllib.error.HTTPError as err:
        return err.code, err.read(), err.headers.get("Content-Type", "")


def post(url: str, body: bytes, *, content_type: str = "application/json") -> tuple[int, dict]:
    request = urllib.request.Request(url + "api/labels", data=body, method="POST",
                                     headers={"Content-Type": content_type})
    try:
        with urllib.request.urlopen(request, timeout=10) as answer:
            return answer.status, json.loads(answer.read())
    except urllib.error.HTTPError as err:
        return err.code, json.loads(err.read())


def raw_request(url: str, method: str, path: str, *, headers: dict | None = None,
                body: bytes | None = None) -> tuple[int, bytes]:
    """A request with the path exactly as given (urllib would not send some of these)."""
    host, port = url.split("//")[1].rstrip("/").split(":")
    connection = http.client.HTTPConnection(host, int(port), timeout=10)
    try:
        connection.request(method, path, body=body, headers=headers or {})
        answer = connection.getresponse()
        return answer.status, answer.read()
    finally:
        connection.close()


def page_body(states: list[dict]) -> bytes:
    return json.dumps({"states": states}).encode()


def pairs(intervals) -> list[list[float]]:
    return [[item.start, item.end] for item in intervals]


def test_session_lists_every_frame_with_its_time_and_the_labels_of_the_file(
        start_labeler, demo_labels_copy):
    labeler = start_labeler(demo_labels_copy)
    status, body, content_type = get(labeler.url + "api/session")
    assert status == 200 and content_type == "application/json"
    session = json.loads(body)
    assert session["bag"] == "patrol_bag"
    assert session["topic"] == "/camera/image_raw/compressed"
    assert session["start_ns"] == str(START_NS)
    assert len(session["times"]) == FRAMES
    last_s = (FRAMES - 1) * PERIOD_S
    assert session["times"][:3] == [0.0, 0.25, 0.5] and session["times"][-1] == last_s
    assert session["offsets_ns"][-1] == round(last_s * 1e9)
    names = [state["name"] for state in session["labels"]["states"]]
    assert names == list(load_labels(DEMO_LABELS).states)
    door = session["labels"]["states"][0]
    assert door["name"] == DOOR
    assert len(door["in_view"]) == len(DEMO_TRUTH.laps), "the door is in view once a lap"
    assert door["in_view"] == pairs(DEMO_TRUTH.states[DOOR].in_view)
    assert door["holds"] == pairs(DEMO_TRUTH.states[DOOR].holds)
    assert session["recognizers"] == []


def test_page_and_its_files_are_served_from_the_package(start_labeler, tmp_path):
    labeler = start_labeler(tmp_path / "labels.yaml")
    status, page, content_type = get(labeler.url)
    assert status == 200 and content_type.startswith("text/html")
    assert b'src="/static/labeler.js"' in page and b"http" not in page.replace(b"http-equiv", b"")
    for name, kind in (("labeler.js", "text/javascript"), ("intervals.js", "text/javascript"),
                       ("labeler.css", "text/css")):
        status, text, content_type = get(labeler.url + "static/" + name)
        assert status == 200 and content_type.startswith(kind) and len(text) > 1000
        assert b"//cdn" not in text and b"https://" not in text


def test_frames_and_thumbnails_are_jpeg_decoded_by_the_shared_decoder(start_labeler, tmp_path):
    labeler = start_labeler(tmp_path / "labels.yaml")
    status, full, content_type = get(labeler.url + "api/frame/0")
    assert status == 200 and content_type == "image/jpeg"
    image = cv2.imdecode(np.frombuffer(full, np.uint8), cv2.IMREAD_COLOR)
    assert image.shape == (480, 640, 3)
    status, small, _ = get(labeler.url + f"api/thumb/{FRAMES - 1}")
    assert status == 200
    assert cv2.imdecode(np.frombuffer(small, np.uint8), cv2.IMREAD_COLOR).shape == (120, 160, 3)
    first, last = (cv2.imdecode(np.frombuffer(get(labeler.url + f"api/thumb/{index}")[1],
                                              np.uint8), cv2.IMREAD_COLOR)
                   for index in (0, 40))
    assert np.abs(first.astype(int) - last.astype(int)).mean() > 10, "frames 0 and 40 differ"


@pytest.mark.parametrize(("path", "status", "words"), [
    (f"/api/frame/{FRAMES}", 404, f"{FRAMES} frames"),
    ("/api/thumb/99999", 404, f"0 to {FRAMES - 1}"),
    ("/api/frame/-1", 400, "not a non-negative integer"),
    ("/api/frame/1.5", 400, "not a non-negative integer"),
    ("/api/thumb/abc", 400, "not a non-negative integer"),
    ("/static/../../setup.py", 404, "leaves the page"),
    ("/static/%2e%2e/%2e%2e/data/demo_patrol/labels.yaml", 404, "leaves the page"),
    ("/static/labeler.py", 404, "no static file"),
    ("/api/frame/0/../../../etc/passwd", 404, "leaves the page"),
    ("/data/demo_patrol/patrol_bag/metadata.yaml", 404, "nothing at"),
])
def test_bad_paths_get_a_4xx_with_a_message(start_labeler, tmp_path, path, status, words):
    labeler = start_labeler(tmp_path / "labels.yaml")
    code, body = raw_request(labeler.url, "GET", path)
    assert code == status
    message = json.loads(body)["error"]
    assert words in message and "Traceback" not in message


def test_a_foreign_host_header_and_other_methods_are_refused(start_labeler, tmp_path):
    labeler = start_labeler(tmp_path / "labels.yaml")
    code, body = raw_request(labeler.url, "GET", "/api/session",
                             headers={"Host": "attacker.example:80"})
    assert code == 403 and "not this machine" in json.loads(body)["error"]
    code, body = raw_request(labeler.url, "DELETE", "/api/labels")
    assert code == 405 and "POST /api/labels" in json.loads(body)["error"]
    code, _ = raw_request(labeler.url, "POST", "/api/frame/3", body=b"{}",
                          headers={"Content-Type": "application/json"})
    assert code == 405


MALFORMED = [
    (b"{not json", "does not parse"),
    (b"[1, 2]", "one key 'states'"),
    (json.dumps({"states": {"a": {}}}).encode(), "must be a list"),
    (page_body([{"name": "", "in_view": [], "holds": [[1, 2]]}]), "non-empty string"),
    (page_body([{"name": "door", "holds": [[1.0, 2.0]], "colour": "red"}]), "unknown key"),
    (page_body([{"name": "door", "in_view": [[0, 1]], "holds": [[2.0, 3.0]]}]),
     "not inside one in_view interval"),
    (page_body([{"name": "door", "in_view": None, "holds": [[3.0, 2.0]]}]), "start < end"),
    (page_body([{"name": "door", "in_view": None, "holds": [[0, 2], [1, 3]]}]), "overlap"),
    (page_body([{"name": "door", "in_view": None, "holds": "all"}]), "list of [start, end]"),
    (page_body([{"name": "door", "in_view": [], "holds": []}]), "no state has an interval"),
    (page_body([{"name": "a", "in_view": None, "holds": []},
                {"name": "a", "in_view": None, "holds": []}]), "given twice"),
]


@pytest.mark.parametrize(("body", "words"), MALFORMED)
def test_malformed_label_json_is_refused_and_nothing_is_written(
        start_labeler, demo_labels_copy, body, words):
    before = demo_labels_copy.read_bytes()
    labeler = start_labeler(demo_labels_copy)
    status, answer = post(labeler.url, body)
    assert status == 400
    assert words in answer["error"] and "Traceback" not in answer["error"]
    assert demo_labels_copy.read_bytes() == before
    assert sorted(path.name for path in demo_labels_copy.parent.iterdir()) == ["labels.yaml"]


def test_a_post_that_is_not_json_or_too_large_is_refused(start_labeler, demo_labels_copy):
    before = demo_labels_copy.read_bytes()
    labeler = start_labeler(demo_labels_copy)
    status, answer = post(labeler.url, b"states=1", content_type="text/plain")
    assert status == 415 and "application/json" in answer["error"]
    code, body = raw_request(labeler.url, "POST", "/api/labels", body=b"",
                             headers={"Content-Type": "application/json",
                                      "Content-Length": str(64 * 1024 * 1024)})
    assert code == 413 and "larger than" in json.loads(body)["error"]
    assert demo_labels_copy.read_bytes() == before


EXPECTED_SAVED = f"""\
version: 1
origin_ns: 1700000000000000000
bag: patrol_bag
laps:
- [0.0, 35.0]
- [35.0, 70.0]
- [70.0, 104.0]
states:
  {DOOR}:
    in_view:
    - [0.0, 6.0]
    holds:
    - [3.0, 6.0]
  light_on:
    holds:
    - [44.5, 48.0]
"""


def test_save_writes_the_schema_keeps_a_backup_and_reload_reads_it(start_labeler,
                                                                   demo_labels_copy):
    original = demo_labels_copy.read_text()
    labeler = start_labeler(demo_labels_copy)
    states = [{"name": DOOR, "description": "", "in_view": [[0.0, 6.0]],
               "holds": [[3.0, 6.0]]},
              {"name": "light_on", "description": "", "in_view": None, "holds": [[44.5, 48.0]]},
              {"name": "display_on", "description": "", "in_view": [], "holds": []}]
    status, answer = post(labeler.url, page_body(states))
    assert status == 200, answer
    assert answer["states"] == [DOOR, "light_on"]
    backup = demo_labels_copy.with_name("labels.yaml.bak")
    assert answer["backup"] == str(backup)
    assert demo_labels_copy.read_text() == EXPECTED_SAVED
    assert backup.read_text() == original
    truth = load_labels(demo_labels_copy)
    assert truth.origin_ns == START_NS
    assert truth.laps == DEMO_TRUTH.laps, "Save keeps the laps, which the page does not edit"
    assert truth.label(DOOR, START_NS + 3_000_000_000) == 1
    assert truth.label(DOOR, START_NS + 2_750_000_000) == -1
    assert truth.label(DOOR, START_NS + 6_000_000_000) is None

    states[0]["holds"] = [[2.0, 6.0]]
    status, answer = post(labeler.url, page_body(states))
    assert status == 200 and answer["backup"] is None
    assert backup.read_text() == original, "a later save of the session keeps the first backup"
    assert load_labels(demo_labels_copy).laps == DEMO_TRUTH.laps, "and the laps"
    session = json.loads(get(labeler.url + "api/session")[1])
    assert session["labels"]["states"][0]["holds"] == [[2.0, 6.0]]
    leftovers = sorted(path.name for path in demo_labels_copy.parent.iterdir())
    assert leftovers == ["labels.yaml", "labels.yaml.bak"]


def test_labels_with_another_origin_are_shown_and_saved_from_the_bag_start():
    document = yaml.safe_load(DEMO_LABELS.read_text())
    document["origin_ns"] = START_NS + 1_500_000_000
    original = parse_labels(document)
    shifted = page_labels(original, start_ns=START_NS)
    assert shifted["states"][0]["in_view"] == [[item.start + 1.5, item.end + 1.5] for item
                                               in DEMO_TRUTH.states[DOOR].in_view]
    laps = laps_from_bag_start(original, start_ns=START_NS)
    assert laps == [[item.start + 1.5, item.end + 1.5] for item in DEMO_TRUTH.laps]
    truth = truth_from_page(shifted, start_ns=START_NS, bag_name="patrol_bag", laps=laps)
    assert truth.origin_ns == START_NS and truth.names == original.names
    for stamp in range(START_NS, START_NS + round(FRAMES * PERIOD_S * 1e9), 250_000_000):
        assert all(truth.label(name, stamp) == original.label(name, stamp)
                   for name in original.names)
        assert truth.lap_at(stamp) == original.lap_at(stamp)


def test_cli_serves_on_loopback_prints_the_url_and_stops_on_ctrl_c(tmp_path):
    labels = tmp_path / "labels.yaml"
    env = {**os.environ, "PYTHONPATH": str(REPO), "OMP_NUM_THREADS": "1"}
    process = subprocess.Popen(
        [sys.executable, "-m", "clip_state_recognition.cli.main", "label", str(DEMO_BAG),
         "--labels", str(labels), "--port", "0"], stdout=subprocess.PIPE,
        stderr=subprocess.PIPE, text=True, env=env, cwd=tmp_path)
    try:
        lines = [process.stdout.readline(), process.stdout.readline()]
        assert f"{FRAMES} frames" in lines[0] and "(new file)" in lines[0], lines
        url = lines[1].split()[1]
        assert url.startswith("http://127.0.0.1:"), lines
        session = json.loads(get(url + "api/session")[1])
        assert session["labels_exists"] is False and session["labels_path"] == str(labels)
    finally:
        process.send_signal(signal.SIGINT)
        # A hang guard, not a timing: Ctrl-C ends the server in 0.6-0.8 s on an idle AVX2 VM
        # (also with a browser's keep-alive connection open); 20 s ran out only while two
        # test suites shared the machine's two cores.
        process.wait(timeout=60)
    assert process.returncode == 0, process.stderr.read()
    assert not labels.exists()


def test_cli_judges_a_faster_encoder_by_the_recognizers_it_draws(tmp_path, monkeypatch):
    """With the default encoder options the page's recognizers judge a reduced precision by
    their decisions on the bag's frames, as for ``evaluate --bag`` and the node, so that the
    lanes show what the node would publish."""
    if FIXTURE.weights_path() is None or not any(FIXTURE_RECOGNIZERS.glob("*.yaml")):
        pytest.skip("the fixture model or recognizers/fixture/ is missing (make fixture-model)")
    import clip_state_recognition.cli.label as label_cli

    built = []

    def recording(*args, **kwargs):
        built.append(embedder_from_args(*args, **kwargs))
        return built[-1]

    monkeypatch.setattr(label_cli, "embedder_from_args", recording)
    args = build_parser("label").parse_args(
        ["label", str(DEMO_BAG), "--recognizers", str(FIXTURE_RECOGNIZERS), "--model",
         "fixture-clip", "--model-config", str(FIXTURE.config), "--device", "cpu",
         "--cache-dir", str(tmp_path / "cache")])
    tracks, failures = label_cli.decide_tracks(args, index_bag_frames(DEMO_BAG))
    assert failures == 0
    (embedder,) = built
    reduced = [report for report in embedder.encoder_choice.candidates
               if report.precision != "fp32"]
    assert reduced, embedder.encoder_choice.candidates
    for report in reduced:
        if report.parity is None:  # not offered on this CPU: said why
            assert report.problem, report
            continue
        assert report.parity.decisions is not None, report
        assert sorted(report.parity.decisions.names) == sorted(t.name for t in tracks)


def test_cli_refuses_a_broken_labels_file_before_serving(tmp_path, capsys):
    labels = tmp_path / "labels.yaml"
    labels.write_text("version: 1\nstates:\n  door:\n    holds: [[2, 1]]\n")
    assert clip_state(["label", str(DEMO_BAG), "--labels", str(labels), "--port", "0"]) == 2
    error = capsys.readouterr().err
    assert "clip-state label: error:" in error and "start < end" in error
    assert labels.read_text().endswith("[[2, 1]]\n")


def test_session_carries_each_recognizer_s_gate_margin_and_held_value(start_labeler,
                                                                       demo_labels_copy):
    from clip_state_recognition.labeler.sources import RecognizerTrack

    margins = tuple([0.1, -0.2] * (FRAMES // 2) + [0.1] * (FRAMES % 2))
    gates = tuple([0.05, -0.05] * (FRAMES // 2) + [0.05] * (FRAMES % 2))
    held = tuple([True] * FRAMES)   # out of view (gate <= 0) the state holds its last value
    labeler = start_labeler(demo_labels_copy, [RecognizerTrack(DOOR, 0.0, margins, held, gates)])
    _, body, _ = get(labeler.url + "api/session")
    track, = json.loads(body)["recognizers"]
    assert track["gate_margins"] == list(gates) and track["decided"] == list(held)
