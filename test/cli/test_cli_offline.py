"""``clip-state embed`` -> ``optimize`` -> ``evaluate`` end to end on a tiny random model,
and the bad inputs that must end with one error line, exit code 2 and nothing written."""

from __future__ import annotations

import json
from pathlib import Path

import cv2
import numpy as np
import pytest
import torch

from clip_state_recognition.cli.main import main
from clip_state_recognition.core.model_spec import ModelRef
from clip_state_recognition.offline.optimizer.methods import DEFAULT_METHOD
from clip_state_recognition.core.recognizer_file import load_recognizers
from clip_state_recognition.offline.similarity_file import (SimilaritySet, load_similarities,
                                                    save_similarities)
from cli_support import ROOM_DOOR_PROMPT_SPEC, TINY_MODEL_OPTIONS

torch.set_num_threads(1)

QUICK_GA = ["--generations", "5", "--population", "20"]
METHODS = ("OPT-1", "OPT-2", "OPT-3", "ALL", "ONE")


def write_image(path: Path, *, state: bool, index: int) -> None:
    """A 40x48 PNG: a bright left half for the true state, a bright right half otherwise."""
    rng = np.random.default_rng(index + (100 if state else 0))
    image = rng.integers(0, 40, (40, 48, 3)).astype(np.uint8)
    if state:
        image[:, :24] += np.uint8(180)
    else:
        image[:, 24:] += np.uint8(180)
    path.parent.mkdir(parents=True, exist_ok=True)
    assert cv2.imwrite(str(path), image)


def write_dataset(root: Path, *, opt: int = 4, evaluation: int = 2) -> Path:
    for split, count in (("opt", opt), ("eval", evaluation)):
        for state in (True, False):
            for index in range(count):
                write_image(root / split / ("true" if state else "false") / f"img{index}.png",
                            state=state, index=index + (10 if split == "eval" else 0))
    return root


@pytest.fixture(scope="module")
def workspace(tmp_path_factory: pytest.TempPathFactory) -> Path:
    root = tmp_path_factory.mktemp("offline")
    write_dataset(root / "dataset")
    (root / "prompts.yaml").write_text(ROOM_DOOR_PROMPT_SPEC)
    return root


@pytest.fixture(scope="module")
def embedded(workspace: Path) -> Path:
    sims = workspace / "sims.npz"
    assert main(["embed", str(workspace / "dataset"), "--prompts",
                 str(workspace / "prompts.yaml"), *TINY_MODEL_OPTIONS, "--batch-size", "3",
                 "--out", str(sims)]) == 0
    return sims


@pytest.fixture(scope="module")
def optimized(workspace: Path, embedded: Path) -> Path:
    out = workspace / "recognizers"
    assert main(["optimize", str(embedded), *QUICK_GA, "--seed", "3", "--no-progress",
                 "--out", str(out)]) == 0
    return out


def error_line(capsys: pytest.CaptureFixture[str], command: str) -> str:
    """The single error line a failed command printed."""
    lines = capsys.readouterr().err.strip().splitlines()
    assert len(lines) == 1, lines
    assert lines[0].startswith(f"clip-state {command}: error: ")
    return lines[0]


def test_embed_writes_the_similarities_of_every_image(embedded: Path) -> None:
    sims = load_similarities(embedded)
    assert sims.task == "room_door"
    assert sims.a_opt.shape == (8, sims.n_prompts) and sims.a_eval.shape == (4, sims.n_prompts)
    assert list(sims.y_opt) == [1] * 4 + [-1] * 4
    assert sims.ids_opt[0] == "opt/true/img0.png" and sims.ids_eval[-1] == "eval/false/img1.png"
    assert "an open door" in sims.prompts and "a closed gate" in sims.prompts
    assert sims.model_ref == ModelRef("tiny-random", None, None)
    assert np.all(np.abs(sims.a_opt) <= 1.0 + 1e-6)  # cosine similarities


def test_optimize_writes_a_recognizer_per_method_and_the_report(optimized: Path,
                                                                embedded: Path) -> None:
    sims = load_similarities(embedded)
    report = json.loads((optimized / "report.json").read_text())
    assert report["task"] == "room_door" and report["default"] == DEFAULT_METHOD
    assert list(report["results"]) == [DEFAULT_METHOD, *METHODS]
    default_only, errors = load_recognizers([optimized])
    assert errors == [] and [r.name for r in default_only] == ["room_door"]
    assert default_only[0].provenance.method == DEFAULT_METHOD
    recognizers, errors = load_recognizers([optimized, optimized / "methods"],
                                           expected_model=ModelRef("tiny-random", None, None))
    assert errors == []
    by_method = {recognizer.provenance.method: recognizer for recognizer in recognizers}
    for name in METHODS:
        result = report["results"][name]
        assert set(result) == {"R_opt", "R_eval", "threshold", "weights", "seconds"}
        assert 0.0 <= result["R_opt"] <= 100.0 and 0.0 <= result["R_eval"] <= 100.0
        assert len(result["weights"]) == sims.n_prompts
        assert (optimized / "methods" / f"room_door_{name}.yaml").is_file()
        assert (optimized / f"room_door_{name}_margins.png").read_bytes()[:4] == b"\x89PNG"
        recognizer = by_method[name]
        assert recognizer.fitted and recognizer.provenance.n_opt == 8
        assert recognizer.provenance.r_opt == pytest.approx(result["R_opt"] / 100)
        assert recognizer.threshold == result["threshold"]
        assert list(recognizer.weights) == result["weights"]
    assert by_method["OPT-2"].provenance.seed == 3
    assert by_method["OPT-1"].provenance.fitness == "E1"
    assert (f"| task | {DEFAULT_METHOD} | OPT-1 | OPT-2 | OPT-3 | ALL | ONE |"
            in (optimized / "report.md").read_text())


def test_evaluate_accepts_a_folder_with_only_eval(workspace: Path, optimized: Path,
                                                  tmp_path: Path) -> None:
    evaluation_only = tmp_path / "eval_only"
    for image in (workspace / "dataset" / "eval").rglob("*.png"):
        target = evaluation_only / image.relative_to(workspace / "dataset")
        target.parent.mkdir(parents=True, exist_ok=True)
        target.write_bytes(image.read_bytes())
    results = tmp_path / "evaluation.json"
    assert main(["evaluate", str(evaluation_only), "--recognizers", str(optimized),
                 *TINY_MODEL_OPTIONS, "--json", str(results)]) == 0
    report = json.loads((optimized / "report.json").read_text())
    (entry,) = json.loads(results.read_text())["recognizers"]
    assert set(entry["splits"]) == {"eval"} and entry["splits"]["eval"]["n"] == 4
    assert entry["splits"]["eval"]["accuracy"] == pytest.approx(
        report["results"][entry["method"]]["R_eval"])


def test_evaluate_on_images_agrees_with_the_report(workspace: Path, optimized: Path,
                                                   capsys: pytest.CaptureFixture[str]) -> None:
    results = workspace / "evaluation.json"
    capsys.readouterr()
    assert main(["evaluate", str(workspace / "dataset"), "--recognizers", str(optimized),
                 str(optimized / "methods"), *TINY_MODEL_OPTIONS, "--json", str(results)]) == 0
    printed = capsys.readouterr().out
    report = json.loads((optimized / "report.json").read_text())
    document = json.loads(results.read_text())
    assert document["errors"] == [] and len(document["recognizers"]) == len(report["results"])
    for entry in document["recognizers"]:
        expected = report["results"][entry["method"]]
        assert entry["name"] in printed
        assert entry["splits"]["opt"]["n"] == 8 and entry["splits"]["eval"]["n"] == 4
        assert entry["splits"]["opt"]["accuracy"] == pytest.approx(expected["R_opt"])
        assert entry["splits"]["eval"]["accuracy"] == pytest.approx(expected["R_eval"])


def test_evaluate_on_similarities_agrees_with_the_report(embedded: Path, optimized: Path,
                                                         tmp_path: Path) -> None:
    results = tmp_path / "evaluation.json"
    assert main(["evaluate", "--sims", str(embedded), "--recognizers",
                 str(optimized / "methods" / "room_door_OPT-2.yaml"), "--json", str(results)]) == 0
    entry = json.loads(results.read_text())["recognizers"][0]
    expected = json.loads((optimized / "report.json").read_text())["results"]["OPT-2"]
    assert entry["splits"]["eval"]["accuracy"] == pytest.approx(expected["R_eval"])


def test_optimize_with_the_same_seed_writes_the_same_weights(embedded: Path, optimized: Path,
                                                             tmp_path: Path) -> None:
    assert main(["optimize", str(embedded), "--methods", "OPT-2", *QUICK_GA, "--seed", "3",
                 "--no-progress", "--out", str(tmp_path)]) == 0
    again = json.loads((tmp_path / "report.json").read_text())["results"]["OPT-2"]
    first = json.loads((optimized / "report.json").read_text())["results"]["OPT-2"]
    assert again["weights"] == first["weights"]
    assert sorted(p.name for p in tmp_path.iterdir()) == [
        "report.json", "report.md", "room_door.yaml", "room_door_OPT-2_margins.png"]


def test_evaluate_reports_a_broken_file_but_scores_the_others(
        embedded: Path, optimized: Path, tmp_path: Path,
        capsys: pytest.CaptureFixture[str]) -> None:
    broken = tmp_path / "broken.yaml"
    broken.write_text("version: 1\nname: [unclosed\n")
    capsys.readouterr()
    assert main(["evaluate", "--sims", str(embedded), "--recognizers",
                 str(optimized / "methods" / "room_door_ALL.yaml"), str(broken)]) == 2
    captured = capsys.readouterr()
    assert "room_door_all" in captured.out
    assert str(broken) in captured.err


# --- bad input: one error line, exit code 2, nothing written --------------------------------

@pytest.mark.parametrize(("layout", "message"), [
    ("missing", "no such dataset folder"),
    ("one_class", "opt/false: no images"),
    ("no_false_folder", "opt/false: missing folder"),
    ("text_file", "notes.txt: not an image file"),
])
def test_embed_rejects_bad_datasets(workspace: Path, tmp_path: Path, layout: str,
                                    message: str, capsys: pytest.CaptureFixture[str]) -> None:
    dataset = tmp_path / "dataset"
    if layout != "missing":
        write_dataset(dataset, evaluation=0)
    if layout == "one_class":
        for image in (dataset / "opt" / "false").iterdir():
            image.unlink()
    if layout == "no_false_folder":
        for image in (dataset / "opt" / "false").iterdir():
            image.unlink()
        (dataset / "opt" / "false").rmdir()
    if layout == "text_file":
        (dataset / "opt" / "true" / "notes.txt").write_text("labels")
    out = tmp_path / "sims.npz"
    assert main(["embed", str(dataset), "--prompts", str(workspace / "prompts.yaml"),
                 *TINY_MODEL_OPTIONS, "--out", str(out)]) == 2
    assert message in error_line(capsys, "embed")
    assert not out.exists()


def test_embed_names_an_undecodable_image_and_writes_nothing(
        workspace: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    dataset = write_dataset(tmp_path / "dataset", evaluation=0)
    corrupt = dataset / "opt" / "false" / "img9.png"
    corrupt.write_bytes(b"\x89PNG\r\n\x1a\n not really a png")
    assert main(["embed", str(dataset), "--prompts", str(workspace / "prompts.yaml"),
                 *TINY_MODEL_OPTIONS, "--out", str(tmp_path / "sims.npz")]) == 2
    assert f"{corrupt}: not a decodable image" in error_line(capsys, "embed")
    assert sorted(p.name for p in tmp_path.iterdir()) == ["dataset"]


def test_optimize_rejects_mismatched_shapes(tmp_path: Path,
                                            capsys: pytest.CaptureFixture[str]) -> None:
    sims = tmp_path / "bad.npz"
    np.savez(sims, prompts=np.array(["an open door", "a closed door"]),
             polarity=np.array([1, -1]), a_opt=np.zeros((4, 3)), y_opt=np.array([1, 1, -1, -1]))
    out = tmp_path / "out"
    assert main(["optimize", str(sims), "--model", "ViT-B-32", "--out", str(out)]) == 2
    assert "field 'a_opt'" in error_line(capsys, "optimize")
    assert not out.exists()


def test_optimize_rejects_an_unknown_method(embedded: Path, tmp_path: Path,
                                            capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "out"
    assert main(["optimize", str(embedded), "--methods", "OPT-2,OPT-9", "--out",
                 str(out)]) == 2
    assert "unknown method 'OPT-9': use one of OPT-1, OPT-2, OPT-3, ALL, ONE" \
        in error_line(capsys, "optimize")
    assert not out.exists()


def test_optimize_rejects_a_single_class(embedded: Path, tmp_path: Path,
                                         capsys: pytest.CaptureFixture[str]) -> None:
    sims = load_similarities(embedded)
    path = tmp_path / "one_class.npz"
    np.savez(path, prompts=np.array(sims.prompts), polarity=sims.polarity, a_opt=sims.a_opt,
             y_opt=np.ones_like(sims.y_opt))
    assert main(["optimize", str(path), "--out", str(tmp_path / "out")]) == 2
    assert "both states" in error_line(capsys, "optimize")
    assert not (tmp_path / "out").exists()


def test_optimize_needs_a_model_when_the_file_records_none(
        embedded: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    sims = load_similarities(embedded)
    path = save_similarities(SimilaritySet(task="door", prompts=sims.prompts,
                                           polarity=sims.polarity, a_opt=sims.a_opt,
                                           y_opt=sims.y_opt), tmp_path / "anonymous.npz")
    assert main(["optimize", str(path), *QUICK_GA, "--out", str(tmp_path / "out")]) == 2
    assert "records no model" in error_line(capsys, "optimize")
    assert not (tmp_path / "out").exists()
    assert main(["optimize", str(path), *QUICK_GA, "--methods", "ALL", "--model", "ViT-B-32",
                 "--out", str(tmp_path / "out")]) == 0
    recognizers, _ = load_recognizers([tmp_path / "out"])
    assert recognizers[0].model == ModelRef("ViT-B-32", "openai", None)
    assert recognizers[0].provenance.r_eval is None  # the file has no evaluation set
    report = json.loads((tmp_path / "out" / "report.json").read_text())
    assert report["default"] == "ALL" and report["results"]["ALL"]["R_eval"] is None


def test_evaluate_needs_exactly_one_source(optimized: Path,
                                           capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["evaluate", "--recognizers", str(optimized)]) == 2
    assert "give exactly one of DATASET" in error_line(capsys, "evaluate")


def test_evaluate_rejects_recognizers_made_for_another_model(
        workspace: Path, optimized: Path, capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["evaluate", str(workspace / "dataset"), "--recognizers", str(optimized),
                 str(optimized / "methods"), "--model", "ViT-B-32"]) == 2
    errors = capsys.readouterr().err.strip().splitlines()
    assert len(errors) == len(METHODS) + 1  # the paper's five and the default method
    assert all("made for model tiny-random" in line for line in errors)
