"""``clip-state embed --bag``, ``dataset --bag`` and ``evaluate --bag --plots`` end to end on
small bags (mcap and sqlite3) and the demo bag, on the tiny random model; and the labels,
topics and names that match nothing, which exit 2 with one line."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
import torch
import yaml
from rosbags.rosbag2 import StoragePlugin, Writer

from clip_state_recognition.demo.files import DEFAULT_BAG, DEFAULT_LABELS, PROMPT_SPECS
from clip_state_recognition.bags.bag_files import typestore, write_image_bag
from clip_state_recognition.bags.labels import load_labels
from clip_state_recognition.cli.main import main
from clip_state_recognition.offline.similarity_file import load_similarities
from cli_support import ROOM_DOOR_PROMPT_SPEC, TINY_MODEL_OPTIONS, bag_time_of_id

torch.set_num_threads(1)

START_NS = 1_700_000_000_000_000_000
PERIOD_NS = 500_000_000
LAP_FRAMES = 8


def frame(state: bool, index: int) -> np.ndarray:
    """A 40x48 frame: a bright left half while the door is open, a bright right half not."""
    image = np.random.default_rng(index).integers(0, 40, (40, 48, 3)).astype(np.uint8)
    image[:, slice(0, 24) if state else slice(24, 48)] += np.uint8(180)
    return image


def write_two_lap_bag(path: Path, *, storage: str) -> Path:
    """Two laps of 8 frames, 0.5 s apart: the door open for the first 4 of each lap."""
    frames = [(START_NS + index * PERIOD_NS, frame(index % LAP_FRAMES < 4, index), "cam")
              for index in range(2 * LAP_FRAMES)]
    write_image_bag(path, frames, topic="/cam/image", storage=storage)
    return path


def labels_document(*, origin: bool = True) -> dict:
    document = {"version": 1, "laps": [[0.0, 4.0], [4.0, 8.0]],
                "states": {"room_door": {"in_view": [[0.0, 4.0], [4.0, 8.0]],
                                         "holds": [[0.0, 2.0], [4.0, 6.0]]}}}
    if origin:
        document["origin_ns"] = START_NS
    return document


def write_labels(path: Path, document: dict) -> Path:
    path.write_text(yaml.safe_dump(document))
    return path


@pytest.fixture(scope="module", params=["mcap", "sqlite3"])
def small(tmp_path_factory: pytest.TempPathFactory, request: pytest.FixtureRequest) -> dict:
    root = tmp_path_factory.mktemp(f"bag_{request.param}")
    spec = root / "room_door.yaml"
    spec.write_text(ROOM_DOOR_PROMPT_SPEC)
    return {"root": root, "bag": write_two_lap_bag(root / "bag", storage=request.param),
            "labels": write_labels(root / "labels.yaml", labels_document()), "spec": spec}


@pytest.fixture(scope="module")
def fitted(small: dict) -> Path:
    """``room_door.yaml`` fitted on the small bag's lap 1 (embed --bag, then optimize)."""
    sims = small["root"] / "fit_door.npz"
    assert main(["embed", "--bag", str(small["bag"]), "--labels", str(small["labels"]),
                 "--prompts", str(small["spec"]), "--out", str(sims), *TINY_MODEL_OPTIONS]) == 0
    folder = small["root"] / "fitted"
    assert main(["optimize", str(sims), "--methods", "FISHER", "--cv-repeats", "0", "--out",
                 str(folder)]) == 0
    return folder / "room_door.yaml"


def run(capsys, *argv: str) -> tuple[int, str, str]:
    code = main([str(item) for item in argv])
    out, err = capsys.readouterr()
    return code, out, err


def test_embed_bag_fits_on_lap_1_checks_on_lap_2_and_records_the_bag_times(small, capsys):
    out = small["root"] / "door.npz"
    code, stdout, err = run(capsys, "embed", "--bag", small["bag"], "--labels", small["labels"],
                            "--prompts", small["spec"], "--out", out, *TINY_MODEL_OPTIONS)
    assert code == 0, err
    assert "4 true + 4 false fit frames (lap 1)" in stdout
    sims = load_similarities(out)
    truth = load_labels(small["labels"])
    opt_times = [bag_time_of_id(item) for item in sims.ids_opt]
    eval_times = [bag_time_of_id(item) for item in sims.ids_eval]
    assert opt_times == [START_NS + index * PERIOD_NS for index in range(LAP_FRAMES)]
    assert eval_times == [START_NS + index * PERIOD_NS
                          for index in range(LAP_FRAMES, 2 * LAP_FRAMES)]
    assert sims.y_opt.tolist() == [truth.label("room_door", t) for t in opt_times]
    assert sims.y_eval.tolist() == [truth.label("room_door", t) for t in eval_times]
    assert sims.task == "room_door" and sims.a_opt.shape == (8, sims.n_prompts)


def test_dataset_bag_writes_the_same_frames_that_embed_reads_back_alike(small, capsys):
    folder = small["root"] / "dataset"
    code, stdout, err = run(capsys, "dataset", "--bag", small["bag"], "--labels",
                            small["labels"], "--out", folder, "--max-per-class", "3")
    assert code == 0, err
    pngs = {split: sorted((folder / split).glob("*/*.png")) for split in ("opt", "eval")}
    assert [len(pngs["opt"]), len(pngs["eval"])] == [6, 6]
    from_folder = small["root"] / "from_folder.npz"
    from_bag = small["root"] / "from_bag.npz"
    for source, target in ((["embed", folder], from_folder), (["embed", "--bag", small["bag"],
                           "--labels", small["labels"], "--max-per-class", "3"], from_bag)):
        code, _, err = run(capsys, *source, "--prompts", small["spec"], "--out", target,
                           *TINY_MODEL_OPTIONS)
        assert code == 0, err
    a, b = load_similarities(from_folder), load_similarities(from_bag)

    def rows(ids, values):
        times = [int(Path(item).stem.rpartition("_")[2]) if "/" in item
                 else bag_time_of_id(item) for item in ids]
        return dict(zip(times, values.tolist()))

    assert rows(a.ids_opt, a.a_opt).keys() == rows(b.ids_opt, b.a_opt).keys()
    for time, row in rows(a.ids_opt, a.a_opt).items():
        assert row == pytest.approx(rows(b.ids_opt, b.a_opt)[time], abs=1e-5)
    assert rows(a.ids_eval, a.y_eval) == rows(b.ids_eval, b.y_eval)


def test_evaluate_bag_lists_wrong_intervals_and_draws_a_margin_plot_per_state(small, fitted,
                                                                              capsys):
    capsys.readouterr()
    plots, report = small["root"] / "plots", small["root"] / "evaluation.json"
    code, stdout, err = run(capsys, "evaluate", "--bag", small["bag"], "--labels",
                            small["labels"], "--recognizers", fitted,
                            "--plots", plots, "--json", report, *TINY_MODEL_OPTIONS)
    assert code == 0, err
    png = plots / "room_door.png"
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and png.stat().st_size > 5000
    document = json.loads(report.read_text())
    entry = document["per_state"]["room_door"]
    assert "wrong intervals" in stdout and "plots: 1 margin figure(s)" in stdout
    wrong = entry["wrong_intervals"]
    assert sum(item["frames"] for item in wrong) == entry["frames"] - entry["correct"]
    for item in wrong:
        assert item["start_s"] <= item["end_s"] and item["frames"] >= 1


def test_labels_without_origin_ns_exit_2_in_one_line_for_embed_and_evaluate(small, fitted,
                                                                             capsys):
    capsys.readouterr()
    labels = write_labels(small["root"] / "no_origin.yaml", labels_document(origin=False))
    code, _, err = run(capsys, "embed", "--bag", small["bag"], "--labels", labels,
                       "--prompts", small["spec"], "--out", small["root"] / "x.npz",
                       *TINY_MODEL_OPTIONS)
    assert code == 2 and len(err.strip().splitlines()) == 1
    assert "state 'room_door' is in view on no frame" in err and "Unix epoch" in err
    assert f"set origin_ns to the bag's start ({START_NS})" in err
    code, stdout, err = run(capsys, "evaluate", "--bag", small["bag"], "--labels", labels,
                            "--recognizers", fitted, *TINY_MODEL_OPTIONS)
    assert code == 2 and len(err.strip().splitlines()) == 1 and not stdout
    assert "no labelled state is in view on any frame" in err and "Unix epoch" in err


def test_a_state_out_of_view_on_every_frame_and_unmatched_names_exit_2(small, fitted, capsys):
    capsys.readouterr()
    document = labels_document()
    document["states"]["room_door"] = {"in_view": [[100.0, 110.0]], "holds": [[100.0, 105.0]]}
    labels = write_labels(small["root"] / "elsewhere.yaml", document)
    code, _, err = run(capsys, "embed", "--bag", small["bag"], "--labels", labels,
                       "--prompts", small["spec"], "--out", small["root"] / "y.npz",
                       *TINY_MODEL_OPTIONS)
    assert code == 2 and "state 'room_door' is in view on no frame" in err
    renamed = labels_document()
    renamed["states"] = {"front_door": renamed["states"]["room_door"]}
    labels = write_labels(small["root"] / "renamed.yaml", renamed)
    code, _, err = run(capsys, "evaluate", "--bag", small["bag"], "--labels", labels,
                       "--recognizers", fitted, *TINY_MODEL_OPTIONS)
    assert code == 2 and len(err.strip().splitlines()) == 1
    assert "no recognizer is named after a labelled state (labelled: front_door; " \
        "recognizers: room_door)" in err
    code, _, err = run(capsys, "embed", "--bag", small["bag"], "--labels", small["labels"],
                       "--prompts", small["spec"], "--out", small["root"] / "z.npz",
                       "--split", "time:1", *TINY_MODEL_OPTIONS)
    assert code == 2 and "does not hold on no frame of before 1 s" in err


def test_a_bag_without_an_image_topic_names_its_topics_the_same_way_everywhere(tmp_path,
                                                                             capsys):
    bag = tmp_path / "chatter"
    store = typestore()
    writer = Writer(bag, version=Writer.VERSION_LATEST, storage_plugin=StoragePlugin.SQLITE3)
    writer.open()
    connection = writer.add_connection("/chatter", "std_msgs/msg/String", typestore=store)
    message = store.types["std_msgs/msg/String"](data="hello")
    writer.write(connection, START_NS, store.serialize_cdr(message, "std_msgs/msg/String"))
    writer.close()
    labels = write_labels(tmp_path / "labels.yaml", labels_document())
    spec = tmp_path / "room_door.yaml"
    spec.write_text(ROOM_DOOR_PROMPT_SPEC)
    wording = ("has no image topic (sensor_msgs/msg/Image or CompressedImage); its topics: "
               "/chatter (std_msgs/msg/String)")
    for argv in (["embed", "--bag", bag, "--labels", labels, "--prompts", spec, "--out",
                  tmp_path / "x.npz"],
                 ["dataset", "--bag", bag, "--labels", labels, "--out", tmp_path / "ds"]):
        code, _, err = run(capsys, *argv, *(TINY_MODEL_OPTIONS if argv[0] == "embed" else []))
        assert code == 2 and wording in err and len(err.strip().splitlines()) == 1, err
    from clip_state_recognition.bags.bag_files import iter_image_messages
    from clip_state_recognition.errors import BagError

    with pytest.raises(BagError, match=r"has no image topic \(sensor_msgs/msg/Image or "
                       r"CompressedImage\); its topics: /chatter \(std_msgs/msg/String\)"):
        list(iter_image_messages(bag))


def test_embed_bag_on_the_demo_bag_writes_one_file_per_labelled_state(tmp_path, capsys):
    out = tmp_path / "sims"
    code, stdout, err = run(capsys, "embed", "--bag", DEFAULT_BAG, "--labels",
                            DEFAULT_LABELS, "--prompts", PROMPT_SPECS, "--out", out,
                            *TINY_MODEL_OPTIONS)
    assert code == 0, err
    truth = load_labels(DEFAULT_LABELS)
    assert sorted(path.stem for path in out.glob("*.npz")) == sorted(truth.names)
    for name in truth.names:
        sims = load_similarities(out / f"{name}.npz")
        assert {truth.lap_at(bag_time_of_id(item)) for item in sims.ids_opt} == {0}
        assert {truth.lap_at(bag_time_of_id(item)) for item in sims.ids_eval} == {1, 2}
        assert np.sum(sims.y_opt == 1) <= 10 and np.sum(sims.y_opt == -1) <= 10
        assert f"{out / name}.npz: state '{name}'" in stdout
