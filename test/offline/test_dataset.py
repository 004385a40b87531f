"""Labelled image folders: layout, decoding to RGB, batches and the errors users see."""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np
import pytest

from clip_state_recognition.offline.dataset import (iter_image_batches, labels_of, read_image,
                                            scan_image_folder_dataset)
from clip_state_recognition.errors import DatasetError

RED_RGB = (220, 30, 10)


def write(path: Path, image: np.ndarray) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    assert cv2.imwrite(str(path), image)


def red_bgr(height: int = 6, width: int = 8) -> np.ndarray:
    return np.full((height, width, 3), RED_RGB[::-1], dtype=np.uint8)


def make(root: Path, *, evaluation: bool = True) -> Path:
    write(root / "opt" / "true" / "b.png", red_bgr())
    write(root / "opt" / "true" / "a.jpg", red_bgr())
    write(root / "opt" / "false" / "c.bmp", red_bgr())
    if evaluation:
        write(root / "eval" / "true" / "d.png", red_bgr())
        write(root / "eval" / "false" / "e.PNG", red_bgr())
    return root


def test_files_are_listed_true_then_false_sorted_with_labels(tmp_path: Path) -> None:
    dataset = scan_image_folder_dataset(make(tmp_path))
    assert [entry.id for entry in dataset.opt] == ["opt/true/a.jpg", "opt/true/b.png",
                                                   "opt/false/c.bmp"]
    assert list(labels_of(dataset.opt)) == [1, 1, -1]
    assert [entry.id for entry in dataset.eval] == ["eval/true/d.png", "eval/false/e.PNG"]


def test_the_eval_split_is_optional(tmp_path: Path) -> None:
    assert scan_image_folder_dataset(make(tmp_path, evaluation=False)).eval is None


def test_images_are_rgb_uint8_whatever_the_file_holds(tmp_path: Path) -> None:
    write(tmp_path / "colour.png", red_bgr())
    write(tmp_path / "grey.png", np.full((5, 7), 90, dtype=np.uint8))
    write(tmp_path / "alpha.png", np.dstack([red_bgr(), np.full((6, 8), 128, np.uint8)]))
    write(tmp_path / "deep.png", np.full((4, 4, 3), 65535, dtype=np.uint16))
    colour = read_image(tmp_path / "colour.png")
    assert colour.dtype == np.uint8 and colour.shape == (6, 8, 3)
    assert tuple(colour[0, 0]) == RED_RGB
    assert read_image(tmp_path / "grey.png").shape == (5, 7, 3)
    assert tuple(read_image(tmp_path / "alpha.png")[0, 0]) == RED_RGB
    assert tuple(read_image(tmp_path / "deep.png")[0, 0]) == (255, 255, 255)


def test_hidden_files_are_skipped(tmp_path: Path) -> None:
    root = make(tmp_path)
    (root / "opt" / "true" / ".DS_Store").write_bytes(b"\0")
    assert len(scan_image_folder_dataset(root).opt) == 3


def test_batches_cover_every_file_in_order(tmp_path: Path) -> None:
    dataset = scan_image_folder_dataset(make(tmp_path))
    batches = list(iter_image_batches(dataset.opt, batch_size=2))
    assert [len(images) for _, images in batches] == [2, 1]
    assert [entry.id for files, _ in batches for entry in files] == \
        [entry.id for entry in dataset.opt]
    decoded = [(entry.label, read_image(entry.path)) for entry in dataset.opt]
    assert [label for label, _ in decoded] == [1, 1, -1]


@pytest.mark.parametrize(("damage", "message"), [
    (lambda root: (root / "opt" / "false" / "c.bmp").unlink(), "opt/false: no images"),
    (lambda root: (root / "eval" / "true" / "d.png").rename(root / "d.png"),
     "eval/true: no images"),
    (lambda root: (root / "opt" / "true" / "labels.csv").write_text("x"),
     "labels.csv: not an image file"),
    (lambda root: (root / "opt" / "true" / "more").mkdir(), "unexpected folder"),
])
def test_layout_errors_name_the_folder_or_file(tmp_path: Path, damage, message: str) -> None:
    root = make(tmp_path)
    damage(root)
    with pytest.raises(DatasetError, match=message):
        scan_image_folder_dataset(root)


def test_an_empty_class_says_what_layout_is_expected(tmp_path: Path) -> None:
    root = make(tmp_path)
    (root / "opt" / "false" / "c.bmp").unlink()
    with pytest.raises(DatasetError, match="expected DATASET/opt/true, DATASET/opt/false"):
        scan_image_folder_dataset(root)


def test_missing_dataset_and_opt_folder(tmp_path: Path) -> None:
    with pytest.raises(DatasetError, match="no such dataset folder"):
        scan_image_folder_dataset(tmp_path / "nowhere")
    with pytest.raises(DatasetError, match="has no 'opt' folder"):
        scan_image_folder_dataset(tmp_path)


def test_evaluating_needs_only_an_eval_folder(tmp_path: Path) -> None:
    root = make(tmp_path)
    for path in sorted((root / "opt").rglob("*"), reverse=True):
        path.unlink() if path.is_file() else path.rmdir()
    (root / "opt").rmdir()
    dataset = scan_image_folder_dataset(root, require_opt=False)
    assert dataset.opt == () and dataset.eval
    assert {entry.label for entry in dataset.eval} == {1, -1}
    with pytest.raises(DatasetError, match="has no 'opt' folder"):
        scan_image_folder_dataset(root)
    with pytest.raises(DatasetError, match="neither an 'opt' nor an 'eval' folder"):
        scan_image_folder_dataset(root / "eval" / "true", require_opt=False)


def test_an_undecodable_image_is_named(tmp_path: Path) -> None:
    broken = tmp_path / "broken.jpg"
    broken.write_bytes(b"\xff\xd8 truncated")
    with pytest.raises(DatasetError, match="broken.jpg: not a decodable image"):
        read_image(broken)
    empty = tmp_path / "empty.png"
    empty.write_bytes(b"")
    with pytest.raises(DatasetError, match="empty.png"):
        read_image(empty)
