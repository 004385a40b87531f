"""The labelling page in a real browser (system Chromium through Playwright), on the demo bag.

A user labels with the keyboard and the mouse and saves; the file written is what
``clip-state evaluate --bag`` reads. With the fixture recognizers the page marks exactly the
frames where ``evaluate --bag`` disagrees with the labels, and its accuracy box follows
label edits. Set ``CLIP_STATE_LABELER_SCREENSHOT=doc/labeler.png`` to also write the README's
screenshot.
"""

from __future__ import annotations

import dataclasses
import json
import os
import shutil
import struct
from pathlib import Path

import pytest
from labeler_support import (
    DEMO_BAG,
    DEMO_LABELS,
    DEMO_TRUTH,
    DOOR,
    FIXTURE_RECOGNIZERS,
    FRAMES,
)

from clip_state_recognition.bags.labels import Interval, StateTruth, load_labels
from clip_state_recognition.cli.main import main as clip_state
from clip_state_recognition.core.model_spec import ModelSpec
from clip_state_recognition.usecases.bag_evaluation import score_decisions

FIXTURE = ModelSpec.fixture()
PERIOD_S = 0.25
SCREENSHOT_ENV = "CLIP_STATE_LABELER_SCREENSHOT"

SAVED_ALL = f"saved {len(DEMO_TRUTH.states)} states"
EXPECTED_TWO_INTERVALS = f"""\
version: 1
origin_ns: 1700000000000000000
bag: patrol_bag
states:
  {DOOR}:
    in_view:
    - [0.0, 6.0]
    holds:
    - [3.0, 6.0]
"""


def press(page, key: str, times: int = 1) -> None:
    for _ in range(times):
        page.keyboard.press(key)


def go_to_frame(page, index: int) -> None:
    press(page, "Home")
    press(page, "Shift+ArrowRight", index // 10)
    press(page, "ArrowRight", index % 10)
    assert page.inner_text("#frame-index") == f"frame {index + 1} / {FRAMES}"


def lane_rects(page, state: str, kind: str) -> list[tuple[float, float]]:
    selector = f'.lane[data-state="{state}"] rect.{kind}'
    return [(float(rect.get_attribute("x")),
             float(rect.get_attribute("x")) + float(rect.get_attribute("width")))
            for rect in page.query_selector_all(selector)]


def save(page) -> str:
    page.click("#save")
    page.wait_for_function("document.querySelector('#status').className !== ''"
                           " && !document.querySelector('#status').textContent"
                           ".startsWith('saving')")
    return page.inner_text("#status")


def add_state(page, name: str) -> None:
    page.fill("#new-state", name)
    page.press("#new-state", "Enter")
    page.wait_for_selector(f'.lane[data-state="{name}"]')


def test_two_intervals_labelled_with_the_keyboard_save_the_expected_yaml(
        start_labeler, tmp_path, browser_page):
    page, log = browser_page
    labels = tmp_path / "labels.yaml"
    labeler = start_labeler(labels)
    page.goto(labeler.url)
    page.wait_for_selector("#strip img")
    assert "new labels" in page.inner_text("#status")
    add_state(page, DOOR)

    go_to_frame(page, 0)
    press(page, "[")
    go_to_frame(page, 23)
    assert page.inner_text("#bag-time") == "bag time 1700000005.750000000 s"
    press(page, "]")
    press(page, "f")
    go_to_frame(page, 12)
    press(page, "[")
    press(page, "ArrowRight", 11)
    press(page, "]")
    press(page, "t")
    assert lane_rects(page, DOOR, "holds") == [(3.0, 6.0)]
    press(page, "o")
    assert lane_rects(page, DOOR, "holds") == [(3.0, 5.75)], "o marks one frame"
    press(page, "u")
    assert lane_rects(page, DOOR, "inview") == [(0.0, 6.0)]
    assert lane_rects(page, DOOR, "holds") == [(3.0, 6.0)]

    status = save(page)
    assert f"saved 1 state to {labels}" in status
    assert labels.read_text() == EXPECTED_TWO_INTERVALS
    truth = load_labels(labels)
    assert truth.label(DOOR, 1_700_000_002_750_000_000) == -1
    assert truth.label(DOOR, 1_700_000_005_750_000_000) == 1

    page.reload()
    page.wait_for_selector(f'.lane[data-state="{DOOR}"]')
    assert lane_rects(page, DOOR, "holds") == [(3.0, 6.0)]
    assert "labels from" in page.inner_text("#status")
    assert log.errors == []


def test_edges_drag_with_the_mouse_and_the_strip_scrubs(start_labeler, demo_labels_copy,
                                                        browser_page):
    page, log = browser_page
    labeler = start_labeler(demo_labels_copy)
    page.goto(labeler.url)
    page.wait_for_selector(f'.lane[data-state="{DOOR}"]')
    box = page.query_selector(f'.lane[data-state="{DOOR}"] .track').bounding_box()
    span = FRAMES * PERIOD_S

    def x_of(seconds: float) -> float:
        return box["x"] + box["width"] * seconds / span

    middle = box["y"] + box["height"] / 2
    page.mouse.move(x_of(3.0), middle)
    page.mouse.down()
    page.mouse.move(x_of(1.5), middle, steps=4)
    page.mouse.move(x_of(2.0) + 0.5, middle, steps=2)
    page.mouse.up()
    assert lane_rects(page, DOOR, "holds")[0] == (2.0, 6.0)
    press(page, "Control+z")
    assert lane_rects(page, DOOR, "holds")[0] == (3.0, 6.0)
    press(page, "Control+y")
    assert "unsaved" in page.inner_text("#status")
    assert SAVED_ALL in save(page)
    assert load_labels(demo_labels_copy).states[DOOR].holds[0] == Interval(2.0, 6.0)
    assert load_labels(demo_labels_copy).laps == DEMO_TRUTH.laps, "Save keeps the laps"
    assert demo_labels_copy.with_name("labels.yaml.bak").read_text() == DEMO_LABELS.read_text()

    strip = page.query_selector("#strip").bounding_box()
    page.mouse.click(strip["x"] + strip["width"] * 10.1 / span, strip["y"] + 10)
    assert page.inner_text("#frame-index") == f"frame 41 / {FRAMES}"
    press(page, "PageDown")
    assert page.inner_text("#frame-index") == f"frame 141 / {FRAMES}", "door in view at 35 s"

    def view() -> tuple[float, float]:
        box = page.get_attribute(f'.lane[data-state="{DOOR}"] svg', "viewBox").split()
        return float(box[0]), float(box[0]) + float(box[2])

    assert view() == (0.0, span)
    press(page, "+", 2)
    start, end = view()
    assert end - start == pytest.approx(span / 4) and start <= 35.0 < end
    press(page, "End")
    assert view()[1] == pytest.approx(span), "the view follows the cursor"
    strip_frames = [int(image.get_attribute("src").rsplit("/", 1)[1])
                    for image in page.query_selector_all("#strip img")]
    assert min(strip_frames) >= (span - span / 4) / PERIOD_S - 1
    press(page, "0")
    assert view() == (0.0, span)
    page.mouse.move(strip["x"] + strip["width"] / 2, strip["y"] + 10)
    page.mouse.wheel(0, -100)
    page.wait_for_function("document.querySelector('.lane svg').getAttribute('viewBox')"
                           f" !== '0 0 {span:g} 100'")
    start, end = view()
    assert end - start == pytest.approx(0.8 * span) and start > 0 and end < span
    assert log.errors == []


def test_the_page_reads_labels_as_the_labels_module_does(start_labeler, demo_labels_copy,
                                                        browser_page):
    page, log = browser_page
    labeler = start_labeler(demo_labels_copy)
    page.goto(labeler.url)
    page.wait_for_selector(".lane")
    truth = load_labels(DEMO_LABELS)
    times = [index * PERIOD_S for index in range(FRAMES)] + [3.0 - 1e-9, 6.0 + 1e-9, 70.0]
    lanes = [{"in_view": [[item.start, item.end] for item in state.in_view]
              if state.in_view is not None else None,
              "holds": [[item.start, item.end] for item in state.holds]}
             for state in truth.states.values()]
    lanes.append({"in_view": None, "holds": [[10.0, 20.0]]})
    labels = page.evaluate("([lanes, times]) => lanes.map((lane) => times.map("
                           "(t) => window.LabelIntervals.labelAt(lane, t)))", [lanes, times])
    expected = [[state.label_at(t) for t in times] for state in truth.states.values()]
    always = StateTruth("always", (Interval(10.0, 20.0),), None)
    expected.append([always.label_at(t) for t in times])
    assert labels == expected
    arithmetic = page.evaluate("""() => {
        const I = window.LabelIntervals;
        return [I.union([[0, 2], [5, 6]], [[2, 3], [5.5, 8]]),
                I.subtract([[0, 10]], [3, 4]), I.subtract([[0, 2], [3, 5]], [1, 4]),
                I.intersect([[0, 4], [6, 9]], [[3, 7]]), I.normalize([[4, 4], [2, 1]])];
    }""")
    assert arithmetic == [[[0, 3], [5, 8]], [[0, 3], [4, 10]], [[0, 1], [4, 5]],
                          [[3, 4], [6, 7]], []]
    assert log.errors == []


@pytest.fixture(scope="module")
def fixture_runs():
    """The fixture recognizers decided by the labeler, and ``evaluate --bag`` on the same bag."""
    if FIXTURE.weights_path() is None or not any(FIXTURE_RECOGNIZERS.glob("*.yaml")):
        pytest.skip("the fixture model or recognizers/fixture/ is missing (make fixture-model)")
    import torch

    from clip_state_recognition.core.bank import RecognizerBank
    from clip_state_recognition.core.embedding import ClipEmbedder
    from clip_state_recognition.core.recognizer_file import load_recognizers
    from clip_state_recognition.labeler.sources import index_bag_frames, recognizer_tracks
    from clip_state_recognition.usecases.bag_evaluation import evaluate_bag

    torch.set_num_threads(int(os.environ.get("OMP_NUM_THREADS", "1")))
    embedder = ClipEmbedder(FIXTURE, device="cpu")
    recognizers, errors = load_recognizers([FIXTURE_RECOGNIZERS],
                                           expected_model=embedder.model_ref)
    assert not errors, errors
    tracks = recognizer_tracks(index_bag_frames(DEMO_BAG), recognizers, embedder)
    bank = RecognizerBank.build(recognizers, embedder)
    evaluation = evaluate_bag(DEMO_BAG, load_labels(DEMO_LABELS), bank, embedder)
    return tracks, evaluation


def wrong_frames(evaluation, truth, name: str) -> set[int]:
    column = evaluation.names.index(name)
    wrong = set()
    for index, frame in enumerate(evaluation.frames):
        label = truth.label(name, frame.bag_time_ns)
        if label is not None and frame.states[column] != (label > 0):
            wrong.add(index)
    return wrong


def marked_frames(page, name: str) -> set[int]:
    marked = set()
    for rect in page.query_selector_all(f'.lane[data-state="{name}"] rect.disagree'):
        marked.update(range(int(rect.get_attribute("data-first")),
                            int(rect.get_attribute("data-last")) + 1))
    return marked


def accuracy_cell(page, name: str) -> str:
    return page.inner_text(f'#accuracy tr[data-state="{name}"] td.acc')


def test_disagreement_marks_and_accuracy_match_evaluate_bag(start_labeler, demo_labels_copy,
                                                            tmp_path, browser_page,
                                                            fixture_runs):
    page, log = browser_page
    tracks, evaluation = fixture_runs
    assert len(evaluation.frames) == FRAMES
    labeler = start_labeler(demo_labels_copy, tracks)
    page.goto(labeler.url)
    page.wait_for_selector("#accuracy tr[data-state]")
    truth = load_labels(DEMO_LABELS)
    total_marked = 0
    for name, accuracy in evaluation.per_state.items():
        expected = wrong_frames(evaluation, truth, name)
        assert marked_frames(page, name) == expected, name
        assert len(expected) == accuracy.false_positives + accuracy.false_negatives
        assert accuracy_cell(page, name) == f"{100 * accuracy.accuracy:.1f}%"
        total_marked += len(expected)
    assert total_marked > 0, "the fixture recognizers get some demo frames wrong"
    assert page.query_selector_all('.lane[data-state="cabinet_door_open"]') == [], "folded"
    door = next(track for track in tracks if track.name == "door_open")
    assert any(margin is not None for margin in door.gate_margins), "shipped with a gate"
    assert page.query_selector_all('.lane[data-state="door_open"] polyline.gate-margin')
    assert "gate " in page.inner_text("#now-table")

    press(page, "5")
    assert page.get_attribute(".lane.selected", "data-state") == "kitchen_clean"
    go_to_frame(page, 112)
    press(page, "[")
    go_to_frame(page, 135)
    press(page, "]")
    press(page, "t")
    states = dict(truth.states)
    first_lap, *later_laps = states["kitchen_clean"].holds
    assert first_lap.start > 28.0 and first_lap.end == 34.0
    states["kitchen_clean"] = dataclasses.replace(
        states["kitchen_clean"], holds=(Interval(28.0, 34.0), *later_laps))
    edited = dataclasses.replace(truth, states=states)
    names = evaluation.names
    rescored = score_decisions(((frame.bag_time_ns, dict(zip(names, frame.states, strict=True)))
                                for frame in evaluation.frames), edited,
                               names=["kitchen_clean"])["kitchen_clean"]
    assert accuracy_cell(page, "kitchen_clean") == f"{100 * rescored.accuracy:.1f}%"
    assert marked_frames(page, "kitchen_clean") == wrong_frames(evaluation, edited,
                                                                "kitchen_clean")

    assert SAVED_ALL in save(page)
    results = tmp_path / "evaluate.json"
    # The page here decides with a torch fp32 embedder (`fixture_runs`); `evaluate`'s auto can
    # take int8 where the fixture recognizers pass its check, so fp32 is asked for here.
    assert clip_state(["evaluate", "--bag", str(DEMO_BAG), "--labels", str(demo_labels_copy),
                       "--recognizers", str(FIXTURE_RECOGNIZERS), "--model", "fixture-clip",
                       "--model-config", str(FIXTURE.config), "--device", "cpu",
                       "--precision", "fp32", "--json", str(results)]) == 0
    per_state = json.loads(results.read_text())["per_state"]
    for name in evaluation.per_state:
        assert accuracy_cell(page, name) == f"{per_state[name]['accuracy']:.1f}%", name
    assert log.errors == []


def png_size(path: Path) -> tuple[int, int]:
    header = path.read_bytes()[:24]
    assert header[:8] == b"\x89PNG\r\n\x1a\n"
    return struct.unpack(">II", header[16:24])


def test_page_at_1280x800_with_recognizers_has_no_console_errors(start_labeler, tmp_path,
                                                                 browser_page, fixture_runs):
    page, log = browser_page
    tracks, _ = fixture_runs
    labels = tmp_path / "labels.yaml"
    shutil.copyfile(DEMO_LABELS, labels)
    labeler = start_labeler(labels, tracks)
    page.goto(labeler.url)
    page.wait_for_selector("#accuracy tr[data-state]")
    press(page, "2")
    go_to_frame(page, 182)
    page.wait_for_load_state("networkidle")
    page.wait_for_function("document.querySelector('#frame').complete"
                           " && document.querySelector('#frame').naturalWidth === 640")
    overflow = page.evaluate("[document.documentElement.scrollWidth,"
                             " document.documentElement.scrollHeight]")
    assert overflow[0] <= 1280 and overflow[1] <= 800, f"page is {overflow}, not 1280x800"
    for selector in ("#save", "#frame", '.lane[data-state="kitchen_clean"]', "#accuracy"):
        box = page.query_selector(selector).bounding_box()
        assert box and box["y"] + box["height"] <= 800, f"{selector} is below the fold"
    thumbnails = page.evaluate("[...document.querySelectorAll('#strip img')]"
                               ".map((image) => image.naturalWidth)")
    assert len(thumbnails) >= 12 and set(thumbnails) == {160}, thumbnails

    shot = tmp_path / "labeler.png"
    page.screenshot(path=str(shot))
    assert png_size(shot) == (1280, 800)
    assert shot.stat().st_size > 60_000, "a screenshot of frames and lanes, not a blank page"
    target = os.environ.get(SCREENSHOT_ENV)
    if target:
        shutil.copyfile(shot, target)
    assert log.errors == []
